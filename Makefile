# Everything a fresh machine needs is installed from here: a virtual
# environment in .venv, Debian packages for offscreen rendering and the
# headless browser, and the spectator page's npm dependencies.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: demo test lint typecheck bench venv sysdeps web clean compose-test

# The install's own chatter (setuptools warnings) goes to a log, shown only on failure.
$(VENV)/.installed: pyproject.toml constraints.txt
	@echo "setting up $(VENV) (log: $(VENV)/install.log)"
	@$(PYTHON) -m venv $(VENV)
	@{ $(PY) -m pip install --upgrade pip setuptools && \
	   $(PY) -m pip install -c constraints.txt -e '.[dev]' --config-settings editable_mode=strict; } > $(VENV)/install.log 2>&1 || \
	   { tail -n 40 $(VENV)/install.log; exit 1; }
	@touch $@

# A strict editable install links each file (mypy reads the links; the lenient mode's
# import hook it cannot follow): re-link, quietly, so that new modules are seen.
venv: $(VENV)/.installed
	@$(PY) -m pip install --no-deps --no-build-isolation -e . --config-settings editable_mode=strict \
	   > $(VENV)/relink.log 2>&1 || { tail -n 40 $(VENV)/relink.log; exit 1; }

sysdeps:
	@bash docker/sysdeps.sh

web:
	@if [ -f web/package.json ]; then cd web && { [ node_modules/.package-lock.json -nt package-lock.json ] || npm ci --no-audit --no-fund; } && npm run --silent build; fi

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

# docker/compose.yaml built and run for real (a few minutes; not part of `test`): see
# docker/compose-test.sh. Needs root (dockerd, debootstrap) where no Docker daemon answers.
compose-test:
	@bash docker/compose-test.sh

demo: sysdeps web venv
	$(VENV)/bin/pliant demo --out $(OUT)

clean:
	rm -rf $(VENV) build *.egg-info $(OUT) web/node_modules
