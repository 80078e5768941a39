# Two entry points do all set-up on a fresh machine: `make demo` and `make test`.
# A virtual environment is created and the package installed on first use: in .venv for the
# default python3, in .venv-X.Y for another interpreter (`make PYTHON=python3.12 test`), so
# two interpreters never share (or clobber) one environment. A given VENV=DIR is used as is,
# and recreated if it was made with another Python version than PYTHON's.
PYTHON ?= python3
# X.Y of $(PYTHON); empty if it cannot be run.
PYVER := $(shell $(PYTHON) -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)
ifeq ($(origin PYTHON),file)
VENV ?= .venv
else
VENV ?= .venv-$(PYVER)
endif
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# Extra pytest arguments, e.g. PYTEST_ARGS='-m "not slow"'.
PYTEST_ARGS ?=

# X.Y of the environment's interpreter, if the environment exists.
VENV_PYVER := $(shell test -x $(PY) && $(PY) -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)

.PHONY: demo test view clean venv-mismatch

# An existing environment of another Python version is out of date whatever its stamp says.
ifneq ($(VENV_PYVER),$(PYVER))
$(STAMP): venv-mismatch
endif
venv-mismatch: ;

$(STAMP): pyproject.toml setup.py cclik_drake/core/_kernels.cpp
	@test -n "$(PYVER)" || { echo "error: cannot run PYTHON=$(PYTHON)" >&2; exit 2; }
	@if [ -e $(VENV) ] && [ "$(VENV_PYVER)" != "$(PYVER)" ]; then \
	  test -f $(VENV)/pyvenv.cfg || { echo "error: $(VENV) is not a virtual environment" >&2; exit 2; }; \
	  echo "$(VENV) is not a Python $(PYVER) environment: recreating it"; rm -rf $(VENV); fi
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cclik-drake demo --out demo_output

view: $(STAMP)
	$(VENV)/bin/cclik-drake view

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -c 'import sys, importlib.metadata as m; print("Python", sys.version.split()[0], "drake", m.version("drake"))'
	$(PY) -m pytest -q $(PYTEST_ARGS)

clean:
	rm -rf .venv .venv-* demo_output .pytest_cache
