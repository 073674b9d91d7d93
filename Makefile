VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv repro repro-paper test bench shipped clean

venv: $(STAMP)

# torch first, from the CPU wheel pinned here, so that the package's `torch>=2.3` is already met; every
# other package at its version in constraints.txt (what the data stages' recorded outputs were made with)
$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

repro: $(STAMP)
	. $(VENV)/bin/activate && dvc repro

# The paper profile: the same pipeline with profiles/paper.sh's overrides, as one DVC experiment (hours)
repro-paper: $(STAMP)
	. $(VENV)/bin/activate && sh profiles/paper.sh

# the suite on TEST_WORKERS processes, one test file per process at a time (module fixtures built once)
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

bench: $(STAMP)
	$(PY) benchmarks/datagen.py

# The shipped artifacts (models/, reports/eval, reports/eval-500, reports/mbm, reports/tracking, reports/motion_time.json,
# reports/latency/payloads.json) are the
# stages of shipped/dvc.yaml: fetch what the remote holds, then recompute only what is out of date.
shipped: $(STAMP)
	. $(VENV)/bin/activate && (dvc pull shipped/dvc.yaml || true) && dvc repro shipped/dvc.yaml

clean:
	rm -rf $(VENV) data
