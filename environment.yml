# conda users: `conda env create -f environment.yml && conda activate escherkit`
# (top-level pins only; pip installs the package itself and the CPU build of torch)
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
  - pyvista>=0.43
  - pillow>=10
  - tqdm>=4.66
  - ipywidgets>=8
  - jupyterlab>=4
  - papermill>=2.5
  - pip:
      - torch==2.13.0
      - kornia>=0.7
      - diffusers>=0.30
      - transformers>=4.40
      - -e .[dev]
