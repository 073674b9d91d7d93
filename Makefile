VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv repro repro-paper test bench models eval-full clean

venv: $(STAMP)

# torch first, from the CPU wheel pinned here, so that the package's `torch>=2.3` is already met
$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

repro: $(STAMP)
	. $(VENV)/bin/activate && dvc repro

# The paper profile: the same pipeline with profiles/paper.sh's overrides, as one DVC experiment (hours)
repro-paper: $(STAMP)
	. $(VENV)/bin/activate && sh profiles/paper.sh

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) benchmarks/datagen.py

# The shipped models (models/*.pt): 12,000 tasks of training data, then train_ship (the noise predictor) and
# train_ship_x0 (its first-try sibling, predicting the clean trajectory) for each encoding
models: $(STAMP)
	$(VENV)/bin/supernominal datagen --n 12000 --seed 1 --out data/train-12k --report data/train-12k-report
	for e in one-hot numeric less-than supported-range; do \
	  $(VENV)/bin/supernominal train --encoding $$e --data data/train-12k --section train_ship \
	    --out models/$$e.pt --loss-csv reports/train/ship-$$e.csv || exit 1; \
	  $(VENV)/bin/supernominal train --encoding $$e --data data/train-12k --section train_ship_x0 \
	    --out models/$$e-x0.pt --loss-csv reports/train/ship-$$e-x0.csv || exit 1; done

# The committed evaluation (reports/eval, reports/metrics.json) on the shipped models
eval-full: $(STAMP)
	$(VENV)/bin/supernominal evaluate --section evaluate_full

clean:
	rm -rf $(VENV) data
