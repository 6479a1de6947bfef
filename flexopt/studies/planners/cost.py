"""The Eq. (14) / Sec. 4.2 cost keys shared by the optimising planners (K1, K2, torque_weight, u_max)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator

from ...planners.cost import elastic_weights, torque_scale
from ..errors import MISSING, Issue
from ..specs import NonNeg, PosList, Section, Unit, float_list

__all__ = ["CostSpec"]


def _weight(v: Any, what: str) -> str | list[float]:
    if v == "identity":
        return "identity"
    if isinstance(v, str):
        raise ValueError(f'{what} must be "identity" or a list of positive diagonal entries')
    return float_list(v, what, positive=True)


#: an Eq. (14) weight: "identity" or the positive diagonal entries
Weight = Annotated[Literal["identity"] | list[float], BeforeValidator(lambda v, info: _weight(v, info.field_name))]


class CostSpec(Section):
    """Eq. (14) weights K1, K2 ("identity" or a diagonal) and the Sec. 4.2 torque term (weight, u_max)."""

    K1: Weight = "identity"
    K2: Weight = "identity"
    torque_weight: NonNeg = 0.0
    u_max: Annotated[PosList, Unit("N m")] = None

    def cost_options(self) -> dict:
        """Keywords of the planning problems: ``K1``, ``K2`` (None: identity), ``torque_weight``, ``u_max``."""
        w = lambda v: None if v == "identity" else np.asarray(v, float)  # noqa: E731
        return {"K1": w(self.K1), "K2": w(self.K2), "torque_weight": float(self.torque_weight),
                "u_max": None if self.u_max is None else list(self.u_max)}

    def cost_issues(self, n: int, ne: int) -> list[Issue]:
        """The planners' own checks of the weights (:func:`~flexopt.planners.cost.elastic_weights`,
        :func:`~flexopt.planners.cost.torque_scale`) as issues at K1, K2, u_max."""
        issues = []
        opts = self.cost_options()
        for key in ("K1", "K2"):
            try:
                elastic_weights(opts[key], ne, key)
            except ValueError as exc:
                issues.append(Issue(key, str(exc), getattr(self, key), f"{ne} entries (n_e = {ne})"))
        try:
            torque_scale(opts["u_max"], n, opts["torque_weight"])
        except ValueError as exc:
            issues.append(Issue("u_max", str(exc), MISSING if self.u_max is None else self.u_max,
                                f"{n} positive torque limits (N m)"))
        return issues

    def same_cost(self, other: "CostSpec") -> bool:
        """True when ``other`` minimises the same cost (same K1, K2, torque_weight, u_max)."""
        return all(getattr(self, k) == getattr(other, k) for k in ("K1", "K2", "torque_weight", "u_max"))
