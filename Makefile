# Every target creates or updates .venv first, so a fresh clone needs nothing but Python 3.11 and make.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DATA    ?= demo-data
PYTEST_ARGS ?=

.PHONY: all venv demo test test-extended bench clean libusb

all: test

# pyrealsense2 links libusb-1.0 at import. Debian's package is the first choice; where apt is not usable
# (no root, no apt) the libusb-package wheel's copy is preloaded by drivers/realsense.py instead.
libusb:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1)) \
	      || echo "libusb: apt-get failed; falling back to the libusb-package wheel"; \
	  else echo "libusb: not installed system-wide; using the libusb-package wheel"; fi; \
	fi

$(STAMP): pyproject.toml | libusb
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# The CPU wheel of torch lies on this disk; pinning it first keeps pip from pulling a CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

# Python reads compiled modules even where PYTHONDONTWRITEBYTECODE keeps it from writing them: compiling the
# sources once here (up-to-date files are skipped) saves every process of the suite and every `rig` command from
# compiling them again, 1.2 s for a process that imports the learning stack on a 2-core Zen 1.
venv: libusb $(STAMP)
	@$(BIN)/python -m compileall -q -j 0 rig drivers protocols mock tests >/dev/null

demo: venv
	$(BIN)/rig devices --mock
	$(BIN)/rig demo --data $(DATA)

test: venv
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# The acceptance repeats that make test leaves out for time (pytest marker "extended").
test-extended: venv
	$(BIN)/python -m pytest -q -m extended $(PYTEST_ARGS)

bench: venv
	$(BIN)/rig bench all

clean:
	rm -rf $(VENV) .pytest_cache $(DATA)
