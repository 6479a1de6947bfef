"""An ensemble of plants for a robust plan or a gain design: parameter perturbations placed in declared ranges.

Records only (numpy and the plant-parameter registry, :mod:`flexopt.simulation.parameters`): the study schema
builds one to check an entry's ranges without loading the closed loop (``flexopt validate``);
:mod:`~flexopt.planners.robust` re-exports both names.
"""

from __future__ import annotations

import difflib
import itertools
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..diagnostics import OptionError
from ..simulation.parameters import PARAMETER_KINDS, ensemble_parameters
from ..simulation.perturbation import Perturbation
from .options import ENSEMBLE_RULES

__all__ = ["ENSEMBLE_PARAMETERS", "Ensemble"]

# the registry's (simulation.parameters); a later entry: from_ranges reads it
ENSEMBLE_PARAMETERS = ensemble_parameters()
"""The plant parameters an ensemble may vary (fields of :class:`~flexopt.simulation.Perturbation`)."""


@dataclass(frozen=True)
class Ensemble:
    """Plants (parameter perturbations, no initial errors, no noise) with weights summing to 1."""

    plants: tuple[Perturbation, ...]
    weights: np.ndarray
    rule: str = "corners"

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, float)
        if w.shape != (len(self.plants),) or not np.all(w >= 0) or w.sum() <= 0:
            raise OptionError("weights", f"Ensemble needs one weight >= 0 per plant, got {self.weights!r}")
        object.__setattr__(self, "weights", w / w.sum())

    @property
    def size(self) -> int:
        """Number of plants."""
        return len(self.plants)

    @classmethod
    def from_ranges(cls, ranges: Mapping[str, Sequence[float]], rule: str = "corners", order: int = 3,
                    center: bool = True) -> "Ensemble":
        """Plants at the corners (plus the centre) or Gauss-Hermite nodes of ``ranges``.

        ``ranges`` maps parameters of :data:`ENSEMBLE_PARAMETERS` to ``[low, high]``.
        "corners": the 2^d corners, equal weights, and the centre (weight as one
        corner) when ``center``.  "gauss-hermite": the range is read as mean +- 2
        standard deviations of a normal law; ``order`` nodes per parameter
        (probabilists' Hermite), tensor product, the product weights.
        """
        if rule not in ENSEMBLE_RULES:
            raise OptionError("rule", f"ensemble rule must be one of {ENSEMBLE_RULES}, got {rule!r}",
                              " or ".join(ENSEMBLE_RULES))
        if not ranges:
            raise OptionError("ranges", "an ensemble needs at least one parameter range",
                              f"ranges of some of {', '.join(ENSEMBLE_PARAMETERS)}")
        names, lohi = [], []
        known = ensemble_parameters()
        for name, r in ranges.items():
            if name not in known:
                close = difflib.get_close_matches(str(name), known, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise OptionError(name, f"unknown ensemble parameter {name!r}{hint}", "one of " + ", ".join(known))
            r = np.asarray(r, float)
            if r.shape != (2,) or not np.all(np.isfinite(r)) or r[0] > r[1]:
                raise OptionError(name, f"range of {name} must be [low, high] with low <= high, got {r.tolist()!r}",
                                  "[low, high]")
            kind = PARAMETER_KINDS[name]
            if not (kind.contains(r[0]) and kind.contains(r[1])):
                raise OptionError(name, f"range of {name} is outside the parameter's domain: {r.tolist()!r}",
                                  f"a range inside {kind.domain_text()}")
            names.append(name)
            lohi.append(r)
        if rule == "corners":
            pts = [np.array(c) for c in itertools.product(*[(lo, hi) for lo, hi in lohi])]
            if center:
                pts.append(np.array([(lo + hi) / 2 for lo, hi in lohi]))
            w = np.ones(len(pts))
        else:
            if int(order) < 1:
                raise OptionError("order", f"Gauss-Hermite order must be >= 1, got {order!r}", "an integer >= 1")
            x, wx = np.polynomial.hermite_e.hermegauss(int(order))
            wx = wx / wx.sum()
            pts, w = [], []
            for idx in itertools.product(range(int(order)), repeat=len(names)):
                pts.append(np.array([(lo + hi) / 2 + (hi - lo) / 4 * x[i] for (lo, hi), i in zip(lohi, idx)]))
                w.append(float(np.prod([wx[i] for i in idx])))
            w = np.array(w)
        plants = []
        for p in pts:
            kw = dict(zip(names, map(float, p)))
            if "plant_damping" in kw:
                kw["plant_damping"] = min(max(kw["plant_damping"], 0.0), 0.999)
            for k in ("m_tip_scale", "EI_scale"):
                if k in kw and kw[k] <= 0:
                    raise OptionError(k, f"a Gauss-Hermite node of {k} is <= 0 ({kw[k]:g}): narrow the range",
                                      "a range well inside (0, inf)")
            pert = Perturbation()
            for k, v in kw.items():  # each parameter as its registry entry sets it
                pert = PARAMETER_KINDS[k].setter(pert, v, None, None)
            plants.append(pert)
        return cls(tuple(plants), w, rule)

    def mean_plant(self) -> Perturbation:
        """The weighted mean of the plants' parameters (a robust planning model)."""
        kw = {}
        for k in ("m_tip_scale", "EI_scale"):
            kw[k] = float(np.dot(self.weights, [getattr(p, k) for p in self.plants]))
        d = [p.plant_damping for p in self.plants]
        if all(v is not None for v in d):
            kw["plant_damping"] = float(np.dot(self.weights, d))
        return Perturbation(**kw)
