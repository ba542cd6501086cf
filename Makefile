# priorpose: two commands do all set-up on a fresh machine.
#   make demo   create/refresh the environment, install, run the demo on an embedded scene
#   make test   create/refresh the environment, install, run ruff and the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed.stamp
# System libraries: Open3D's wheel links libusb-1.0; MuJoCo's offscreen renderer uses EGL/OSMesa.
SYSTEM_PACKAGES := libusb-1.0-0 libgl1 libegl1 libosmesa6
# For `make test` only: headless Chromium opens the `priorpose view` page (tests/test_viewer.py).
TEST_SYSTEM_PACKAGES := chromium
OUT ?= outputs/demo
# Index for torch, e.g. https://download.pytorch.org/whl/cpu (empty: pip's configured index)
TORCH_INDEX ?=

.PHONY: demo test lint system-deps test-system-deps env clean

demo: env
	$(VENV)/bin/priorpose demo --out $(OUT)

test: env test-system-deps
	$(VENV)/bin/ruff check priorpose plugins tests examples
	OMP_NUM_THREADS=2 $(PY) -m pytest -q -p no:cacheprovider tests plugins/priorpose-geometric/tests

lint: env
	$(VENV)/bin/ruff check priorpose plugins tests examples

# $(call apt_install,PACKAGES,ON_FAILURE): install the missing Debian packages (as root), else
# say how; ON_FAILURE runs when apt-get fails (exit 1, or a message to go on without them).
define apt_install
	@missing=""; for p in $(1); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing system packages:$$missing"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing) >/dev/null \
	      || { echo "could not install:$$missing"; $(2); }; \
	  else \
	    echo "missing system packages:$$missing -- run: sudo apt-get install -y$$missing"; \
	  fi; \
	fi
endef

system-deps:
	$(call apt_install,$(SYSTEM_PACKAGES),exit 1)

test-system-deps:
	$(call apt_install,$(TEST_SYSTEM_PACKAGES),echo "the browser test of the viewer will be skipped")

env: system-deps $(STAMP)

$(STAMP): pyproject.toml plugins/priorpose-geometric/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# CPU build of torch first (plain `torch` could pull a multi-GB CUDA build).
	$(PIP) install -q torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(PIP) install -q -e ".[grasp,test,realsense]" -e plugins/priorpose-geometric
	touch $(STAMP)

clean:
	rm -rf $(VENV) outputs
