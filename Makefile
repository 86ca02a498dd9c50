# mjformation: `make demo` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
BASE   := $(VENV)/.installed-base
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test test-slow test-all bench lint docs digests venv clean

# what the package needs to run (make demo): no test, Ray, RL or NLP extras
$(BASE): pyproject.toml setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip 'setuptools>=77' wheel
	$(PY) -m pip install --quiet -e .
	touch $(BASE)

# the test environment: every extra the suite exercises
$(STAMP): $(BASE)
	$(PY) -m pip install --quiet -e '.[dev,ray,rl,nlp]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(BASE)
	$(VENV)/bin/mjformation run scenes/demo.yaml --out runs/demo --overwrite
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
	rm -rf runs results .pytest_cache
