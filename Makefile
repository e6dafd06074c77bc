# CrushFX: `make demo` renders the default scene, `make test` runs the whole suite.
# Both set everything up first: a .venv with the Python packages, and (as root, when missing) Debian's
# software Vulkan driver, Xvfb and xdotool.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
SYSTEM_PACKAGES := mesa-vulkan-drivers libvulkan1 xvfb xdotool
STAMP := $(VENV)/.installed
# pytest-xdist processes for `make test`: compiling kernels is single-threaded, so two use both cores
TEST_WORKERS ?= 2

.PHONY: setup system demo test lint bench clean

setup: $(STAMP) system

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Install the system packages that are missing, once `apt-get update` has run; without root, print the command.
system:
	@missing=""; \
	for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "missing system packages:$$missing -- run: sudo apt-get update && sudo apt-get install -y$$missing"; \
	  fi; \
	fi

demo: setup
	$(PY) main.py configs/can_crush.toml --headless --out recordings/can_crush.mp4

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: setup
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=15

bench: setup
	$(PY) -m crushfx.bench all

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
