# Conda environment for dhsp-lite (the same packages as pyproject.toml; a test keeps them in step).
# conda env create -f environment.yml && conda activate dhsp-lite
# For a CUDA machine, replace the torch line with a CUDA build of the same version.
name: dhsp-lite
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - --extra-index-url https://download.pytorch.org/whl/cpu
      - torch>=2.1,<2.14
      - numpy>=1.24
      - scipy>=1.10
      - trimesh>=4.0
      - xatlas>=0.0.9
      - rtree>=1.0
      - pillow>=9.0
      - tqdm>=4.60
      - plyfile>=1.0
      - pymeshlab>=2023.12
      - point-cloud-utils>=0.30
      - embreex>=2.17
      - matplotlib>=3.7
      - ipywidgets>=8.0
      - pythreejs>=2.4
      - jupyterlab>=4.0
      - ipykernel>=6.0
      - pytest>=7.0
      - nbval>=0.10
      - ruff>=0.4
      - scikit-image>=0.22
      - dask[distributed]>=2024.1
      - -e .[all]
