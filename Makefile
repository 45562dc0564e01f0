# Two commands do all set-up on a fresh clone: `make demo` (the station only) and `make test`
# (adds training, the lab and the test tools: torch, scikit-learn, playwright, pytest).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
HASH := $(shell cat pyproject.toml | md5sum | cut -c1-8)
DEMO_STAMP := $(VENV)/.installed-demo-$(HASH)
TEST_STAMP := $(VENV)/.installed-test-$(HASH)
PYTEST_ARGS ?=
, := ,

.PHONY: demo test bench venv venv-test sysdeps data peers clean

# pip -q keeps the log short; each step says what it does and the last line what it installed.
# --no-compile: Python writes the bytecode of the modules a run imports, on first import, instead of
# pip compiling all ~5000 installed modules up front (most of them never imported).
define pip_install
	@echo "make: installing $(2) into $(VENV) (pip, $(1)) ..."
	@t0=$$(date +%s); $(BIN)/pip install -q --no-compile --disable-pip-version-check -e '$(1)' \
	  && echo "make: $(2) installed in $$(( $$(date +%s) - t0 )) s; $(VENV) is $$(du -sh $(VENV) | cut -f1)," \
	          "$$($(BIN)/pip list --format=freeze 2>/dev/null | wc -l) packages"
endef

$(BIN)/python:
	@echo "make: creating the virtual environment $(VENV) with $(PYTHON) ..."
	@$(PYTHON) -m venv $(VENV)
	@$(BIN)/python -c 'import pip, sys; sys.exit(int(pip.__version__.split(".")[0]) < 23)' \
	  || { echo "make: updating the venv's old pip ..."; $(BIN)/pip install -q --upgrade pip; }

$(DEMO_STAMP): pyproject.toml | $(BIN)/python
	$(call pip_install,.,aerotag and what the station runs (no torch, no test tools))
	@rm -f $(VENV)/.installed-demo-*
	@touch $@

$(TEST_STAMP): pyproject.toml | $(BIN)/python
	$(call pip_install,.[test],aerotag with the test$(,) training and lab extras (torch$(,) scikit-learn$(,) playwright$(,) pytest))
	@rm -f $(VENV)/.installed-*
	@touch $@ $(DEMO_STAMP)

venv: $(DEMO_STAMP)
venv-test: $(TEST_STAMP)

# Debian packages the tests need (browser); installed only when run as root and missing.
sysdeps:
	@if [ "$$(id -u)" = 0 ] && ! command -v chromium >/dev/null; then \
	  echo "make: installing Debian's chromium for the browser tests (apt-get) ..."; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver; \
	fi

data: venv
	$(BIN)/gcs data fetch

demo: venv
	$(BIN)/gcs demo

test: venv-test sysdeps data peers
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: venv-test data
	$(BIN)/gcs bench all

# Another ground station for tests/test_vehicle_mavproxy.py: MAVProxy, beside the venv rather than in it.
# Its wheel requires opencv-python and vtk (for map modules a headless MAVProxy never loads); in the venv
# they would shadow our headless OpenCV, and --no-deps there would break `pip check`. The test runs it
# with the venv's python and pymavlink, this folder on PYTHONPATH.
PEERS := .peers/mavproxy
$(PEERS)/bin/mavproxy.py: | $(BIN)/python
	@echo "make: installing MAVProxy (the test's other ground station) into $(PEERS) ..."
	@$(BIN)/pip install -q --no-compile --disable-pip-version-check --no-deps --target $(PEERS) \
	  mavproxy==1.8.75 pyserial==3.5
peers: $(PEERS)/bin/mavproxy.py

clean:
	rm -rf $(VENV) .peers build *.egg-info
