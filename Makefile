# The two commands of the README. Each builds .venv from the repo's own files first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-fast lint clean browser

# The browser tests drive the console in Debian's headless Chromium and its ChromeDriver.
BROWSER_PKGS := chromium chromium-driver
APT := DEBIAN_FRONTEND=noninteractive apt-get -y -q

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/mrc experiment --out runs/study

browser:
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO="sudo -n"; \
	  if command -v apt-get >/dev/null; then \
	    echo "installing Debian's $(BROWSER_PKGS) for the browser tests"; \
	    $$SUDO $(APT) install $(BROWSER_PKGS) >/dev/null 2>&1 || \
	      { $$SUDO apt-get -q update >/dev/null 2>&1 && $$SUDO $(APT) install $(BROWSER_PKGS) >/dev/null 2>&1; } || \
	      echo "warning: could not install $(BROWSER_PKGS): the browser tests will be skipped"; \
	  else echo "warning: no apt-get for $(BROWSER_PKGS): the browser tests will be skipped"; fi; \
	fi

test: $(STAMP) browser
	$(BIN)/ruff check schemas services mrc_cli tests
	$(BIN)/mypy
	$(BIN)/pytest -q

test-fast: $(STAMP)
	$(BIN)/pytest -q -m 'not slow'

lint: $(STAMP)
	$(BIN)/ruff check schemas services mrc_cli tests
	$(BIN)/mypy

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
