# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.nsf-installed

.PHONY: install test test-fast demo clean

install: $(STAMP)

# A torch already importable by $(PYTHON) (a GPU user's build) is kept: the venv then sees the
# interpreter's site-packages. Otherwise the CPU wheel torch==2.13.0 is installed into the venv.
$(STAMP): pyproject.toml
	@if [ ! -x $(PY) ]; then \
	  if $(PYTHON) -c "import torch" 2>/dev/null; then \
	    echo "nsf: keeping the torch of $(PYTHON) (venv with system site-packages)"; \
	    $(PYTHON) -m venv --system-site-packages $(VENV); \
	  else $(PYTHON) -m venv $(VENV); fi; fi
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

# The whole suite, one test process per core; the Ray tests run one after another in one of them
# and the tests of the shared fitted scene in one (tests/conftest.py: xdist groups).
test: install
	$(PY) -m pytest -q -n auto --dist loadgroup $(PYTEST_ARGS)

# The edit loop: everything but the slow and the Ray tests, one test process per core (each
# test runs torch on one thread: tests/conftest.py).
test-fast: install
	$(PY) -m pytest -q -n auto -m "not slow and not ray" $(PYTEST_ARGS)

demo: install
	$(VENV)/bin/nsf demo $(DEMO_ARGS)

clean:
	rm -rf $(VENV) nsf-workspace nsf-demo .pytest_cache
