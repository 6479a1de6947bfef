"""flexopt's per-user cache directories (the standard library only: what ``flexopt validate`` reads without
loading numba; :mod:`flexopt.numerics.jitcache` re-exports them)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_root", "numba_cache_dir"]


def cache_root() -> Path:
    """flexopt's per-user cache directory: ``$FLEXOPT_CACHE`` or ``~/.cache/flexopt``."""
    root = os.environ.get("FLEXOPT_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "flexopt")
    return Path(root)


def numba_cache_dir() -> Path:
    """Directory of the compiled kernels (under :func:`cache_root`)."""
    return cache_root() / "numba"
