.PHONY: setup format lint test reproduce docs
setup:
	bash scripts/setup.sh dev
format: setup
	.venv/bin/ruff format .
	.venv/bin/ruff check --fix .
lint: setup
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/lint-imports
test:
	bash scripts/test.sh
reproduce:
	bash scripts/reproduce.sh apple --profile cpu
docs: setup
	.venv/bin/python -m sphinx -W --keep-going -b html docs docs/_build/html
