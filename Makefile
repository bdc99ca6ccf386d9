# Two commands on a fresh machine with only python3:  make demo  |  make test
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.catavs-installed

.PHONY: demo test test-all install lint clean

# setuptools prints an informational 'Editable installation' note for every editable install
# of a package-dir layout like ours (not a problem to fix): filtered by its text, nothing else.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip uninstall --quiet -y opencv-python-headless 2>/dev/null || true  # replaced by opencv-contrib-python-headless: never both
	PYTHONWARNINGS='ignore:Editable installation' $(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/catavs demo --report reports/demo

# The fast suite on TEST_WORKERS processes (pytest-xdist; `make test TEST_WORKERS=0`: in one process).
# --dist loadgroup: the tests of one xdist_group (tests/conftest.py) stay on one worker.
TEST_WORKERS ?= 2
PYTEST_PARALLEL = -n $(TEST_WORKERS) --dist loadgroup

test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_PARALLEL)

# Everything (what CI runs), in one process: the slow system tests (multi-process runs, network
# namespaces) have not been checked side by side on two workers.
test-all: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) reports build *.egg-info
