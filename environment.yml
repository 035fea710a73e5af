# conda users: `conda env create -f environment.yml && conda activate escherkit`
# (top-level pins only; pip installs the package with all extras and torch, the CPU build:
# PyTorch's CPU index is an extra index, and its 2.13.0+cpu wins over PyPI's CUDA 2.13.0)
name: escherkit
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - numpy>=1.24
  - scipy>=1.11
  - shapely>=2.0
  - matplotlib>=3.7
  - pillow>=10
  - tqdm>=4.66
  - pip:
      - --extra-index-url https://download.pytorch.org/whl/cpu
      - torch==2.13.0
      - -e .[dev]
