# The contract: `make demo` and `make test` work on a fresh clone with nothing installed.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.deps-stamp
# The whole suite runs in a network namespace with only loopback when the kernel lets us
# (CI runs as root), so no DDS packet can leave this machine whatever a test does.
NETNS  := $(shell unshare -n true 2>/dev/null && echo 'unshare -n')

.PHONY: install demo test lint bench clean

$(STAMP): requirements.txt requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	touch $@

install: $(STAMP)
	$(PY) -m pip install -q --no-deps --no-build-isolation --force-reinstall .

demo: install
	$(VENV)/bin/dnav demo

lint: $(STAMP)
	$(VENV)/bin/ruff check dnav_ros test launch setup.py

test: install lint
	$(NETNS) sh -c '{ [ -z "$(NETNS)" ] || ip link set lo up; } && $(PY) -m pytest -q test'

bench: install
	$(VENV)/bin/dnav bench perception --points 20000 --json

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
