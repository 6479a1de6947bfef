"""The shipped example studies (``studies/*.toml``): found in the installed wheel or in the source tree.

The wheel carries them as the package data of ``flexopt.examples`` (``pyproject.toml`` maps the source
tree's ``studies/`` folder there); an editable install or a checkout reads ``studies/`` itself.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["examples_dir", "example_names", "example_path"]


def examples_dir() -> Path:
    """The folder of the shipped studies."""
    source = Path(__file__).resolve().parents[2] / "studies"
    if source.is_dir() and any(source.glob("*.toml")):
        return source
    from importlib.util import find_spec

    spec = find_spec("flexopt.examples")  # a namespace package of data files: its one folder
    return Path(next(iter(spec.submodule_search_locations))) if spec is not None else source


def example_names() -> list[str]:
    """The names of the shipped studies (``paper``, ``quick``, ...), sorted."""
    return sorted(p.stem for p in examples_dir().glob("*.toml"))


def example_path(name: str) -> Path:
    """The file of the shipped study ``name``; a KeyError naming the known ones when there is none."""
    path = examples_dir() / f"{name}.toml"
    if not path.is_file():
        raise KeyError(f"no shipped study {name!r}; shipped: {', '.join(example_names())}")
    return path
