# escherkit: `make test` and `make demo` set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# the torch the set-up installs (the package itself accepts torch>=2.1): the CPU build from
# PyTorch's CPU index, or, where that index cannot be reached, the same version from the
# default index (on Linux that is the CUDA build). An already installed torch is kept.
TORCH       ?= 2.13.0
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu

.PHONY: setup bytecode test lint demo reports bench clean clean-notebooks

$(STAMP): pyproject.toml setup.py
	@echo "== set-up in $(VENV): pip, torch, then escherkit[dev] (a few minutes on a fresh machine)"
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	@if $(PY) -c "import torch" 2>/dev/null; then \
	  echo "== torch $$($(PY) -c 'import torch; print(torch.__version__)') is installed: kept"; \
	elif $(PY) -c "import urllib.request as u; u.urlopen('$(TORCH_INDEX)/torch/', timeout=15)" \
	     2>/dev/null; then \
	  echo "== torch $(TORCH), CPU build, from $(TORCH_INDEX)"; \
	  $(PY) -m pip install "torch==$(TORCH)" --index-url $(TORCH_INDEX) \
	  || { echo "== no torch $(TORCH) from $(TORCH_INDEX): torch==$(TORCH) from the default index"; \
	       $(PY) -m pip install "torch==$(TORCH)"; }; \
	else \
	  echo "== $(TORCH_INDEX) cannot be reached: torch==$(TORCH) from the default index"; \
	  $(PY) -m pip install "torch==$(TORCH)"; \
	fi
	PYTHONWARNINGS="ignore:Editable installation" $(PY) -m pip install -e ".[dev]"
	@# the tile editor's browser test: Debian's chromium and its driver, where apt-get can
	@# (as root); elsewhere the test skips and says why
	@if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then \
	  echo "== chromium and chromedriver are installed: kept"; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  echo "== chromium + chromium-driver (apt-get) for the editor's browser test"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    chromium chromium-driver >/dev/null) \
	  || echo "== apt-get could not install chromium: the browser test will skip"; \
	fi
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)
	@echo "== set-up done"

setup: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# escherkit's own modules compiled to bytecode, the files changed since compiled again: a
# Python that may not write it (PYTHONDONTWRITEBYTECODE set, as on some CI machines)
# would otherwise compile every module at every start (0.3 s of each command)
bytecode: $(STAMP)
	@$(PY) -m compileall -q escherkit >/dev/null

test: $(STAMP) lint bytecode
	MPLBACKEND=Agg $(PY) -m pytest -q

# the offline generation report (the demo profile: notebook 04), into reports/demo/
# (ignored by git); it ends by naming the HTML to open
demo: $(STAMP) bytecode
	$(PY) -m escherkit.reports demo

# every notebook at published sizes, into reports/ (updates its index and figures)
reports: $(STAMP) bytecode
	$(PY) -m escherkit.reports full

# strip outputs and editor metadata from the source notebooks (after JupyterLab saved them)
clean-notebooks: $(STAMP)
	$(PY) -m escherkit.nbclean notebooks/[0-9][0-9]_*.ipynb

bench: $(STAMP) bytecode
	$(PY) benchmarks/bench_embedding.py
	$(PY) benchmarks/bench_render.py
	$(PY) benchmarks/bench_tiling.py
	$(PY) benchmarks/bench_step.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_escherize.py
	$(PY) benchmarks/bench_editor.py
	$(PY) benchmarks/stress_validity.py

clean:
	rm -rf $(VENV) .pytest_cache build dist
