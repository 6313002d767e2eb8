# The two commands of the README: `make run` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test test-slow lint format typecheck bench clean browser

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# The dashboard's browser test needs Debian's chromium (Playwright drives it; it never
# downloads a browser). Best effort: installed where we are root with apt-get, else the
# test is skipped with the reason.
browser:
	@if [ -x /usr/bin/chromium ]; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		(apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
		|| echo "chromium could not be installed: the browser test will be skipped"; \
	else echo "no chromium and not root: the browser test will be skipped"; fi

run: $(STAMP)
	$(VENV)/bin/semnav up $(ARGS)

test: $(STAMP) browser
	$(PY) -m ruff format --check schemas services tests benchmarks docs README.md
	$(PY) -m ruff check schemas services tests benchmarks
	$(PY) -m mypy schemas services tests benchmarks
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

test-slow: $(STAMP)
	$(PY) -m pytest -m slow $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m ruff format --check schemas services tests benchmarks docs README.md
	$(PY) -m ruff check schemas services tests benchmarks

format: $(STAMP)
	$(PY) -m ruff format schemas services tests benchmarks docs README.md
	$(PY) -m ruff check --fix schemas services tests benchmarks

typecheck: $(STAMP)
	$(PY) -m mypy schemas services tests benchmarks

# Each bench runs as a module from the repository root: python -m benchmarks.bench_cbf
bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do m=$$(basename $$b .py); echo "== $$m"; \
		$(PY) -m benchmarks.$$m || exit 1; done
	@echo "== issue 16 summary (ratios measured side by side in one run)"; \
		$(PY) -m benchmarks.summary

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
