VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv repro test bench clean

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

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) benchmarks/datagen.py

clean:
	rm -rf $(VENV) data
