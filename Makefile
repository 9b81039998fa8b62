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

# The whole suite: the Ray tests one after another in a pytest process of their own (each starts
# a local cluster; a cluster fixture cannot connect from inside a pytest-xdist worker), beside the
# rest on one test process per core, the tests of the shared fitted scene in one of them
# (tests/conftest.py). The Ray tests' output follows the rest's; the exit status is non-zero if
# either failed.
test: install
	@$(PY) -m pytest -q -m ray $(PYTEST_ARGS) > .pytest-ray.log 2>&1 & ray=$$!; \
	$(PY) -m pytest -q -n auto --dist loadgroup -m "not ray" $(PYTEST_ARGS); rest=$$?; \
	wait $$ray; ray_status=$$?; echo "--- the Ray tests:"; cat .pytest-ray.log; rm -f .pytest-ray.log; \
	test $$rest -eq 0 -a $$ray_status -eq 0

# The edit loop: everything but the slow and the Ray tests, one test process per core (each
# test runs torch on one thread: tests/conftest.py).
test-fast: install
	$(PY) -m pytest -q -n auto --dist loadgroup -m "not slow and not ray" $(PYTEST_ARGS)

demo: install
	$(VENV)/bin/nsf demo $(DEMO_ARGS)

clean:
	rm -rf $(VENV) nsf-workspace nsf-demo .pytest_cache
