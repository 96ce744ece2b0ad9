# The two commands of the README: `make run` (main job) and `make test` (the suite).
.PHONY: setup run demo test bench clean

setup:
	@bash scripts/setup.sh

run: setup
	.venv/bin/assemblage studio --session default --port 8080

demo: setup
	.venv/bin/assemblage demo --out out

test: setup
	.venv/bin/python -m pytest -q

bench: setup
	.venv/bin/python benchmarks/run.py

clean:
	rm -rf out .pytest_cache build src/*.egg-info
