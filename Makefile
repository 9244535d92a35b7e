# Set-up and checks from a bare checkout. `make test` and `make demo` create .venv when it
# is missing and install the package (editable) with its test extras.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.cbf_safety-installed

.PHONY: test demo install clean system-tools

install: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP) system-tools
	$(PY) -m pytest -q test

# The two-host tests (test/ros/test_hosts.py) make network namespaces: iproute2 and nftables.
# As root with apt-get they are installed when missing; elsewhere those tests skip (no
# namespaces without root) or fail with the install hint.
system-tools:
	@if ! command -v nft >/dev/null 2>&1 || ! command -v ip >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get install -y -qq --no-install-recommends nftables iproute2 >/dev/null \
	    || { apt-get update -qq && apt-get install -y -qq --no-install-recommends \
	         nftables iproute2 >/dev/null; }; \
	  else \
	    echo 'note: nft or ip missing (Debian: nftables, iproute2); the two-host tests need them'; \
	  fi; \
	fi

demo: $(STAMP)
	$(VENV)/bin/cbf_safety demo

clean:
	rm -rf $(VENV) build install log *.egg-info
