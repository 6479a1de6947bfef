# A second install route, with conda-forge's Ipopt (the `ipopt` executable Pyomo calls, and the library cyipopt
# builds against) instead of scripts/bootstrap.sh's build from Debian's source:
#   conda env create -f environment.yml && conda activate flexopt && flexopt doctor
# The Python packages are the ones pyproject.toml declares (installed from this checkout by pip, editable).
name: flexopt
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - ipopt>=3.14
  - cyipopt>=1.3
  - numpy>=1.26
  - scipy>=1.11
  - sympy>=1.12
  - numba>=0.59
  - pyomo>=6.7
  - pandas>=2.1
  - matplotlib>=3.8
  - pydantic>=2.5
  - pyarrow>=14
  - pip:
      - -e ".[dev,dask,docs]"
