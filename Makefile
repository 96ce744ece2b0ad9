# The two commands of the README: `make run` (main job) and `make test` (the suite).
.PHONY: setup run demo test lint golden bench clean

setup:
	@bash scripts/setup.sh

run: setup
	.venv/bin/assemblage studio --session default --port 8080

demo: setup
	.venv/bin/assemblage demo --out out

test: setup lint
	.venv/bin/python -m pytest -q

lint: setup
	.venv/bin/ruff check src tests benchmarks
	.venv/bin/ruff format --check src tests benchmarks

golden: setup  # rewrite tests/golden/*.png from today's output; look at them before committing
	ASSEMBLAGE_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest -q -k golden

bench: setup
	.venv/bin/python benchmarks/run.py

clean:
	rm -rf out .pytest_cache build src/*.egg-info
