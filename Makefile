# mjformation: `make demo` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test test-slow test-all bench lint docs digests venv clean

$(STAMP): pyproject.toml setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,ray,rl]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mjformation run scenes/demo.yaml --out runs/demo
	cp runs/demo/video.mp4 videos/demo.mp4
	@echo "video: videos/demo.mp4   metrics: runs/demo/metrics.json"

test: lint
	$(PY) -m pytest -q -m "not slow" -n 2

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

test-all: $(STAMP)
	$(PY) -m pytest -q -n 2

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[bench]'
	for f in bench/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done

lint: $(STAMP)
	$(VENV)/bin/ruff check mjformation tests bench setup.py

# regenerate docs/scenario.md's controller-parameter tables from the Params dataclasses
docs: $(STAMP)
	$(PY) -m mjformation.controllers.describe docs/scenario.md

# behaviour check for refactors: every trajectory array against the recorded digests
digests: $(STAMP)
	$(PY) bench/trajectory_digests.py --check tests/data/trajectory_digests.json

clean:
	rm -rf runs .pytest_cache
