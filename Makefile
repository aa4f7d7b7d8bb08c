# Two entry points (see README): `make demo` and `make test`. Both create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch pinned here: pip takes the CPU build that lies on this machine's disk;
	# a loose requirement could pull a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[service,test]'
	touch $(STAMP)

# The dashboard tests drive Debian's Chromium (never a downloaded browser).
$(VENV)/.browser:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	else echo "note: no chromium and no root apt-get: the browser tests will be skipped"; fi
	@mkdir -p $(VENV) && touch $@

# The OpenAPI client generator of tests/services/api/test_openapi.py, in a venv of its own: it pins typer<0.28.
GEN := $(VENV)/gen/bin/openapi-python-client
$(GEN):
	$(PY) -m venv $(VENV)/gen
	$(VENV)/gen/bin/pip install -q 'openapi-python-client>=0.21,<0.30'

# Two pytest-xdist workers, a file per group and the slowest groups first (tests/conftest.py);
# `make test PYTEST_ARGS=` runs them one after the other in one process.
PYTEST_ARGS ?= -n 2 --dist loadgroup --no-loadscope-reorder

.PHONY: setup demo test bench
setup: $(STAMP) $(GEN)

demo: $(STAMP)
	$(BIN)/motionlearn demo --data-dir data

test: $(STAMP) $(VENV)/.browser $(GEN)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python -m bench
