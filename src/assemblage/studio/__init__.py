"""The interactive breeding studio: session logic (`session`) and the web UI (`app`)."""
