# The README's two commands: `make demo` and `make test`. Both work on a fresh machine.
PYTHON ?= python3.11
VENV ?= .venv
STAMP := $(VENV)/.installed-stamp
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test install system-deps bench clean cluster-demo

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run make PYTHON=python3"; exit 1; }
	@[ -x $(VENV)/bin/python ] || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	@# open3d and open3d-cpu are one module under two names: a venv made before pyproject asked for
	@# open3d-cpu drops the open3d dist first, so the two never write over each other
	@if grep -q "open3d-cpu" pyproject.toml && $(VENV)/bin/python -c "import sys, platform, importlib.metadata as m; m.version('open3d'); sys.exit(not (sys.platform == 'linux' and platform.machine() == 'x86_64'))" 2>/dev/null; then \
	  echo "replacing open3d with open3d-cpu in $(VENV)"; $(VENV)/bin/pip uninstall -y -q open3d; fi
	$(VENV)/bin/pip install -q -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

# open3d links against Debian's libusb-1.0-0; install it when the loader cannot find it.
system-deps:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing Debian package libusb-1.0-0 (needed by open3d)"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq libusb-1.0-0; \
	fi

demo: $(STAMP)
	$(VENV)/bin/semplan plan

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m "not cluster"

# Loopback cluster: PostgreSQL + Redis + two dagster-celery workers plan three sites, then stop (deploy/README.md).
cluster-demo: $(STAMP)
	$(VENV)/bin/pip install -q -e '.[cluster]'
	bash deploy/cluster_demo.sh

bench: $(STAMP)
	@for f in bench/bench_*.py; do echo "== $$f"; $(VENV)/bin/python $$f || exit 1; done

clean:
	rm -rf .semplan out
