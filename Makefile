# silmocap: `make demo` runs the pipeline on the shipped sample session, `make test` the test suite.
# Both set up .venv themselves (make setup, idempotent).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench sample clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/system-deps.sh
	@bash scripts/system-deps.sh
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check --upgrade pip >/dev/null
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@$(PY) -c "import open3d, cv2, skimage, skan, mcap" || { echo "setup: a dependency does not import (see above)" >&2; exit 1; }
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/silmocap demo

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) -m bench

# Regenerates the sample session shipped in data/sample (see README).
sample: setup
	$(VENV)/bin/silmocap render mixed -o data/sample --cameras 4 --frames 60 --seed 7 --force

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
