# escherkit: `make test` and `make demo` set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test lint demo reports bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev]"
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP) lint
	MPLBACKEND=Agg $(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m escherkit.reports demo --only 04

reports: $(STAMP)
	$(PY) -m escherkit.reports full

bench: $(STAMP)
	$(PY) benchmarks/bench_embedding.py
	$(PY) benchmarks/bench_render.py
	$(PY) benchmarks/bench_tiling.py
	$(PY) benchmarks/bench_step.py
	$(PY) benchmarks/bench_sweep.py

clean:
	rm -rf $(VENV) .pytest_cache
