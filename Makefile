VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
TORCH := torch==2.13.0

.PHONY: install train test lint clean

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install $(TORCH)

# Re-install when the package metadata changes.
$(VENV)/.installed: $(PY) setup.cfg pyproject.toml
	$(PIP) install -e ".[test]"
	touch $@

install: $(VENV)/.installed

train: install
	$(PY) -m sb3_d4td3.train

test: install
	$(VENV)/bin/ruff check sb3_d4td3 tests benchmarks sb3_d4td3_hook.py setup.py
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest tests

lint: install
	$(VENV)/bin/ruff check sb3_d4td3 tests benchmarks sb3_d4td3_hook.py setup.py
	$(VENV)/bin/ruff format --check sb3_d4td3 tests benchmarks sb3_d4td3_hook.py setup.py

clean:
	rm -rf $(VENV) build *.egg-info
