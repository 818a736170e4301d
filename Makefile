# HM-VFAS developer entry points. Each target creates .venv and installs what it needs on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed-stamp
DEMO_OUT ?= out/demo
# torch: the CPU build by default. For NVIDIA GPUs: make venv TORCH_INDEX_URL=<PyTorch's CUDA wheel index for your
# CUDA version, as pytorch.org's install selector gives it> (same torch version, CUDA build).
TORCH ?= torch==2.13.0
TORCH_INDEX_URL ?=

.PHONY: venv demo test lint bench system-deps clean help

help:
	@echo "make demo   - set up .venv and run the full system on the bundled sample video"
	@echo "make test   - set up .venv, run ruff, mypy and the test suite"
	@echo "make bench  - run the benchmarks in bench/ (numbers, not tests)"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	# torch first, pinned: the CPU build lying on local disk (an unpinned torch pulls a multi-GB CUDA build)
	$(PIP) install --quiet $(TORCH) $(if $(TORCH_INDEX_URL),--index-url $(TORCH_INDEX_URL))
	$(PIP) install --quiet -e '.[dev,cluster,sumo]'
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	# native CPU kernels of the face networks, every ISA level in one library (g++, ~30 s of CPU in parallel files):
	# without them a face stage builds them in the background and uses torch's operators meanwhile
	$(PY) -m models.native || echo "warning: native kernels not built; the face networks will use torch's operators"
	touch $(STAMP)

venv: $(STAMP)

# Debian packages the browser test needs (headless Chromium). Installed only when missing and when root.
system-deps:
	@if [ ! -x /usr/bin/chromium ]; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	      || { echo "error: could not install Debian chromium (needed by the browser test)"; exit 1; }; \
	  else echo "error: /usr/bin/chromium missing; run 'sudo apt-get install chromium'"; exit 1; fi; \
	fi

demo: venv
	$(VENV)/bin/hmvfas demo --out $(DEMO_OUT)

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy control dms models bridge

test: venv system-deps lint
	$(VENV)/bin/python -m pytest

bench: venv
	$(PY) -m bench

clean:
	rm -rf $(VENV) out build *.egg-info
