# The two commands: `make demo` and `make test`. Both create .venv when missing and are
# idempotent: the install step re-runs only when pyproject.toml changes.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint install browser clean-demo screenshots

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# Browser tests need Debian's chromium. Install it where we can (root + apt-get); elsewhere the
# browser tests skip with a reason (and fail under CI=true).
browser:
	@if [ ! -x /usr/bin/chromium ] && [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
		echo "installing chromium (apt-get)"; \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
		|| echo "chromium install failed: browser tests will skip (or fail under CI=true)"; \
	fi

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP) browser
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy labeling inference
	$(BIN)/python -m pytest tests

# The README's pictures: the browser tests, writing their screenshots into docs/screenshots
# (a plain test run writes them to a temporary folder).
screenshots: $(STAMP) browser
	HAZARDNAV_SCREENSHOTS=docs/screenshots $(BIN)/python -m pytest tests/test_ui_annotate.py \
		tests/test_ui_jobs.py tests/test_ui_livemap.py tests/test_ui_suggest.py tests/test_ui_polygon.py

demo: $(STAMP)
	$(BIN)/hazardnav --db demo/hazardnav.db demo

clean-demo:
	rm -rf demo
