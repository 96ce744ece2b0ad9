"""`python -m assemblage` runs the command line."""

import sys

from assemblage.cli import main

sys.exit(main())
