# srrc_ros developer entry points. A fresh machine needs only: make demo, make test.
#
# .venv is created and updated idempotently: the stamp file below is rebuilt only when a
# requirements/constraints/packaging file changes, so a second `make test` installs nothing.

PYTHON ?= python3.11
VENV ?= $(CURDIR)/.venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.srrc_installed
PIP := $(VPY) -m pip install --no-input --disable-pip-version-check
PYTEST_ARGS ?=

# Console scripts of the editable install land in $(VENV)/bin (PEP 660 install below); the
# colcon layout's $(VENV)/lib/srrc_ros is added too in case of a legacy `setup.py develop`.
export PATH := $(VENV)/bin:$(VENV)/lib/srrc_ros:$(PATH)

# DDS stays on this machine: shared-memory transport only (config/fastdds_shm.xml).
# ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT leaves discovery to that profile; LOCALHOST and
# ROS_LOCALHOST_ONLY=1 make rmw_fastrtps override it with UDP sockets on 0.0.0.0 (see
# srrc_ros/__init__.py and test/test_dds_localhost.py).
export FASTRTPS_DEFAULT_PROFILES_FILE := $(CURDIR)/config/fastdds_shm.xml
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE := SYSTEM_DEFAULT
unexport ROS_LOCALHOST_ONLY
# Per-invocation domain for demo/bench (the test suite picks its own in test/conftest.py).
RUN_DOMAIN = ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 100 + 1 ))}

.PHONY: venv test demo bench lint lint-fix clean distclean

venv: $(STAMP)

$(VPY):
	@$(PYTHON) -c 'import sys, platform; \
	  ok = sys.version_info[:2] == (3, 11) and platform.machine() == "x86_64"; \
	  sys.exit(0 if ok else "srrc_ros needs CPython 3.11 on x86-64 (ROS 2 Jazzy wheels); " \
	           "set PYTHON=/path/to/python3.11")'
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(VPY) requirements.txt requirements-dev.txt constraints.txt \
          setup.py setup.cfg package.xml srrc_ros/__init__.py
	$(PIP) -c constraints.txt -r requirements-dev.txt
	$(PIP) --no-deps --no-build-isolation --use-pep517 -e .
	touch $@

test: $(STAMP)
	$(VPY) -m pytest $(PYTEST_ARGS)

demo: $(STAMP)
	$(RUN_DOMAIN) $(VPY) -m srrc_ros.tools.demo

bench: $(STAMP)
	$(RUN_DOMAIN) $(VPY) -m srrc_ros.tools.bench

lint: $(STAMP)
	$(VENV)/bin/ruff check srrc_ros test setup.py

lint-fix: $(STAMP)
	$(VENV)/bin/ruff check --fix srrc_ros test setup.py

clean:
	rm -rf build install log report bench_out *.egg-info .pytest_cache .ruff_cache
	find . -path ./.venv -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
