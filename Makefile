# One-command set-up: `make demo` and `make test` create .venv and install everything.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2

.PHONY: demo test test-slow lint bench clean lock docs chromium

# Exact versions from requirements.lock (torch first: the CPU build on this disk), then the
# project itself without resolving anything again.
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -r requirements.lock
	$(BIN)/python -m pip install -q --no-deps -e .
	touch $(STAMP)

# Re-resolve pyproject's ranges in a scratch venv and write the exact versions to the lock.
lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install -q --upgrade pip
	.lock-venv/bin/python -m pip install -q torch==2.13.0
	.lock-venv/bin/python -m pip install -q '.[dev,learned,cluster]'
	{ echo "# Exact versions of every package \`make\` installs (CPU torch 2.13.0 included)."; \
	  echo "# Regenerate with \`make lock\` after changing pyproject.toml's dependencies; commit the result."; \
	  .lock-venv/bin/python -m pip freeze --exclude-editable | grep -v '^bt_search' \
	    | sed 's/^torch==\([0-9.]*\)+cpu$$/torch==\1/'; } > requirements.lock
	rm -rf .lock-venv

demo: $(STAMP)
	$(BIN)/bt-search demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# The browser tests (tests/test_replay.py) open the replay page in Debian's chromium.
chromium:
	command -v chromium >/dev/null || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)

test: lint chromium
	$(BIN)/python -m pytest -q -n $(JOBS)

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n $(JOBS) -m slow || [ $$? -eq 5 ]  # 5: no slow test yet

# docs/leaves.md from the leaves' declarations (tests/test_docs.py fails when it is stale)
docs: $(STAMP)
	$(BIN)/bt-search leaves --markdown > docs/leaves.md

bench: $(STAMP)
	$(BIN)/python benchmarks/foundation.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
