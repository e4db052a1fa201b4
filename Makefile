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

# The main job: sim_bridge and navigator as two processes over DDS (shared memory, localhost
# discovery) fly a medium_dynamic episode with the shipped model; outcome, timings and a
# top-down trajectory PNG. Seed 101 (sim_bridge seeds are not the evaluation's, so no table
# reports it): the first from 100 up that the model flies to the goal (100 ends in a collision).
demo: install
	$(NETNS) sh -c '{ [ -z "$(NETNS)" ] || ip link set lo up; } && \
	  FASTDDS_BUILTIN_TRANSPORTS=SHM ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	  $(VENV)/bin/dnav demo-flight --scenario medium_dynamic --seed 101 --out demo_flight.png'

lint: $(STAMP)
	$(VENV)/bin/ruff check dnav_ros test launch setup.py

# Two pytest-xdist workers, each with its own block of DDS domains, a module on one worker:
# half the suite waits on processes, DDS and numba's one-off compilation, so two workers fill
# two cores where one leaves a core idle. TEST_JOBS=0 runs it in one process.
TEST_JOBS ?= 2

test: install lint
	$(NETNS) sh -c '{ [ -z "$(NETNS)" ] || ip link set lo up; } && \
	  $(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile test'

bench: install
	$(VENV)/bin/dnav bench perception --points 20000 --json

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
