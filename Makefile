# Set-up and checks from a bare checkout. `make test` and `make demo` create .venv when it
# is missing and install the package (editable) with its test extras.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.cbf_safety-installed

.PHONY: test demo install clean

install: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q test

demo: $(STAMP)
	$(VENV)/bin/cbf_safety demo

clean:
	rm -rf $(VENV) build install log *.egg-info
