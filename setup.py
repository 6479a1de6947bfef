"""The one thing pyproject.toml cannot say: the package flexopt.examples is the folder studies/ (the shipped
studies go into the wheel without a second copy in the source tree)."""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["flexopt*"]), "flexopt.examples"],
      package_dir={"flexopt.examples": "studies"})
