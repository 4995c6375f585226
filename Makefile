# Two commands on a fresh machine: `make demo` and `make test`. Each installs what is missing first.
PYTHON ?= python3
PIP := $(PYTHON) -m pip
STAMP := .make/installed

.PHONY: setup demo test lint clean

# The stamp alone can go stale (a fresh Python environment with the checkout kept), so check the import too.
setup:
	@(cd / && $(PYTHON) -c 'import fgloc, gtsam, open3d') 2>/dev/null || rm -f $(STAMP)
	@$(MAKE) --no-print-directory $(STAMP)

# open3d needs the system library libusb-1.0-0; install it (apt) when it is absent.
$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
		echo "installing libusb-1.0-0 (needed by open3d)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; \
	fi
	$(PIP) install -q -e '.[dev]'
	@mkdir -p .make && touch $(STAMP)

demo: setup
	$(PYTHON) -m fgloc demo

test: setup
	$(PYTHON) -m pytest -q

lint: setup
	$(PYTHON) -m ruff check fgloc tests tools eval

clean:
	rm -rf .make results .pytest_cache
