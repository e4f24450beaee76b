# The two commands of the README: `make demo` (main job) and `make test` (test suite).
# Each sets up .venv from scratch when needed (scripts/bootstrap.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.avgsim-bootstrap

.PHONY: demo test test-quick test-basilisk lint bench setup constraints clean

$(STAMP): pyproject.toml constraints.txt scripts/bootstrap.sh scripts/install_deps.py
	AVGSIM_VENV=$(VENV) bash scripts/bootstrap.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/avgsim demo --overwrite

# Lint first: a ruff finding fails `make test`, and so CI (.ci/run).
test: $(STAMP) lint
	$(PY) -m pytest -q -n auto --dist loadgroup

test-quick: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadgroup -m "not slow"

# The Basilisk adapter in Basilisk (tests_basilisk/, docs/basilisk.md), in an environment of
# its own: bsk needs older numpy, matplotlib, pandas and pillow than constraints.txt pins.
test-basilisk:
	AVGSIM_VENV=.venv-bsk AVGSIM_EXTRAS=basilisk bash scripts/bootstrap.sh
	.venv-bsk/bin/python -m pytest -q tests_basilisk tests/test_basilisk.py

# ruff; the layers' import contracts (pyproject.toml [tool.importlinter]); numpydoc's
# validation of the public API below the studies (scripts/lint_docs.py).
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) scripts/lint_imports.py
	$(PY) scripts/lint_docs.py

bench: $(STAMP)
	$(PY) bench/run.py

# Rewrite constraints.txt (the versions CI installs) from .venv, keeping its header.
constraints: $(STAMP)
	{ sed -n '/^#/!q;p' constraints.txt; $(PY) -m pip freeze --all --exclude-editable | grep -v '^#'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	touch $(STAMP)

clean:
	rm -rf $(VENV) .venv-bsk build dist *.egg-info
