# jaxplan: two entry points, both safe on a fresh machine.
#   make demo   set everything up, then run the main job (embedded models)
#   make test   set everything up, then run the test suite
#   make test-fast  the fast tier: the suite without the tests marked slow (tests/conftest.py SLOW)
#   make lint   ruff and the type check of the public API (pyproject.toml's [tool.ruff], [tool.mypy])
#   make experiments  regenerate the paper's analyses (experiments/configs/*.toml)
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
DEMO_OUT ?= demo-out
# the CPU build of torch that lies on this machine's disk (an unpinned torch pulls a multi-GB CUDA build)
WHEELS ?= /opt/wheels

.PHONY: setup demo test test-fast lint bench experiments clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v apt-get >/dev/null && ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0 && \
	  { echo "installing libusb-1.0-0 (needed by open3d)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null)); } || true
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(if $(wildcard $(WHEELS)),--find-links $(WHEELS)) -e '.[test,robot,cluster]'
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/jaxplan demo --out $(DEMO_OUT)

test: setup
	$(PY) -m pytest -p no:dash -q -n 2 --dist loadfile

lint: setup
	$(PY) -m ruff check .
	$(PY) -m mypy

test-fast: setup
	$(PY) -m pytest -p no:dash -q -m "not slow"

# regenerate every committed analysis (experiments/configs/*.toml -> experiments/results/<name>/);
# resumable: cases with a row are skipped (delete a results.jsonl to redo it, or give OUT=dir to regenerate
# all of them elsewhere); the batches run as tasks of a local Ray on this machine's cores (the cluster extra)
OUT ?= experiments/results
experiments: setup
	$(VENV)/bin/jaxplan experiment run --ray --out $(OUT) experiments/configs/*.toml

bench: setup
	$(PY) benchmarks/bench_planner.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
