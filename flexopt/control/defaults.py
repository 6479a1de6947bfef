"""The control layer's numeric defaults, declared once (no import): what the study layer's resource estimates
read without loading the recursion's compiled kernels (``flexopt validate``)."""

from __future__ import annotations

__all__ = ["RECURSION_MAX_STEPS"]

RECURSION_MAX_STEPS = 100_000
"""The backward recursion's step limit (:func:`~flexopt.control.recursion.backward_recursion`'s ``max_steps``
default): a recursion that needs more stops with status "failed"."""
