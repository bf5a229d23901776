# Everything a fresh machine needs is installed from here: a virtual
# environment in .venv, Debian packages for offscreen rendering and the
# headless browser, and the spectator page's npm dependencies.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: demo test lint typecheck bench venv sysdeps web clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip setuptools
	$(PY) -m pip install -q -e '.[dev]' --config-settings editable_mode=strict
	touch $@

# A strict editable install links each file; re-link so new modules are seen.
venv: $(VENV)/.installed
	@$(PY) -m pip install -q --no-deps --no-build-isolation -e . --config-settings editable_mode=strict

sysdeps:
	@bash docker/sysdeps.sh

web:
	@if [ -f web/package.json ]; then cd web && { [ -d node_modules ] || npm ci --no-audit --no-fund; } && npm run --silent build; fi

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: venv
	$(VENV)/bin/mypy -p pliant.shared -p pliant.server -p pliant.client -p pliant.bench -p pliant.cli

test: sysdeps web venv lint typecheck
	cd web && npm test --silent
	$(VENV)/bin/pytest -q

bench: venv sysdeps
	$(VENV)/bin/pliant bench tracking --out $(OUT)/tracking
	$(VENV)/bin/pliant bench contact --out $(OUT)/contact

demo: sysdeps web venv
	$(VENV)/bin/pliant demo --out $(OUT)

clean:
	rm -rf $(VENV) build *.egg-info $(OUT) web/node_modules
