"""How robust is a plan?  Sensitivity curves, insensitivity widths and Monte Carlo over uncertain plants.

One plan (a :class:`~flexopt.simulation.prepared.ClosedLoop`) runs on many
plants, each a :class:`~flexopt.simulation.perturbation.Perturbation` of the
planning model; what is measured is the **residual vibration**: the peak and
the RMS tip deflection over the residual window [t_f, t_f + t_after] (the
largest over the links), in metres.

Three analyses, each a result object of one contract (:class:`RobustnessResult`):

* :class:`SensitivityCurve` (:func:`sensitivity_curve`): the residual against
  one plant parameter over a range (default 0.6-1.4 with 41 points for the
  scale factors), and its **insensitivity width**: the continuous band around
  the nominal value where the residual stays within a tolerance
  (:func:`flexopt.numerics.bands.sampled_band`, the one definition of a band,
  shared with :func:`flexopt.trajectories.shaping.insensitivity_band`);
* :class:`SensitivityMap` (:func:`sensitivity_map`): the same over a 2-D grid
  (EI x tip mass by default);
* :class:`MonteCarloResult` (:func:`monte_carlo`): N plants drawn from declared,
  seeded distributions (:class:`Distribution`, :func:`draw_plants`), and the
  distribution of the residual: median, p90, p99, max, the fraction above a
  tolerance.

**Percentage residual vibration.**  As in the input-shaping literature (the
Singer-Seering V is the residual of the shaped command relative to that of the
unshaped one), a residual is also given as a percentage of a *reference run*:
the rigid computed-torque baseline (:func:`~flexopt.simulation.baselines.rigid_desired`)
at the same t_f, **on the same plant** (at the same parameter value, or the
same Monte Carlo draw).  ``percent = 100 * residual(plan, plant) /
residual(reference, plant)``.  The relative tolerance (default 5 %) is read
against that percentage, the absolute one (``tolerance_m``) against the
residual itself.

**Failed plants are counted, not dropped.**  A run that does not reach
t_f + t_after (blow-up, integrator failure, skipped plan) has residual +inf:
it is outside every tolerance, it ends a band, it sits at the top of the
Monte Carlo distribution (quantiles are empirical, inverted CDF, no
interpolation), and ``n_failed`` / ``outcomes`` count it.  Where the
reference failed, the percentage is undefined (NaN) and the percentage
statistics leave that plant out (``n_reference_failed`` counts it).

Plant parameters: the registry of :mod:`flexopt.simulation.parameters` (:data:`PARAMETER_KINDS`; a per-link
kind takes ``[k]``, 1-based: ``"m_tip_scale[2]"`` is the tip mass of link 2 only), which lists them.  Every Monte
Carlo plant has its own noise seed.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Callable, ClassVar, Literal, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:  # pandas is imported by the functions that build tables; the closed loop by the runs
    import pandas as pd

    from ..model.dynamics import ArmModel
    from .closed_loop import RunSummary
    from .prepared import ClosedLoop

from ..diagnostics import OptionError, join_codes
from ..model.links import Arm
from ..numerics.bands import Band, sampled_band
from ..numerics.values import as_float
from .parameters import DEFAULT_RANGE, PARAMETER_KINDS, ParameterKind, PlantParameter, plant_parameter
from .perturbation import Perturbation

__all__ = [
    "ParameterKind", "PlantParameter", "PARAMETER_KINDS", "plant_parameter", "sensitivity_grid", "DEFAULT_RANGE",
    "DEFAULT_POINTS", "DEFAULT_TOLERANCE_PCT", "Distribution", "DISTRIBUTIONS", "draw_plants", "curve_plants",
    "map_plants", "plant_row", "PlantRuns", "RobustnessResult", "SensitivityCurve", "SensitivityMap",
    "MonteCarloResult", "sensitivity_curve", "sensitivity_map", "monte_carlo", "empirical_quantile",
    "RESIDUAL_MEASURES",
]

#: the number of points of a sensitivity curve (its default range: :data:`~flexopt.simulation.parameters.DEFAULT_RANGE`)
DEFAULT_POINTS = 41
#: default relative tolerance: 5 % of the reference run's residual
DEFAULT_TOLERANCE_PCT = 5.0
#: the residual measures: peak and RMS tip deflection over the residual window (largest link)
RESIDUAL_MEASURES = ("peak", "rms")


def sensitivity_grid(value_range: Sequence[float] = DEFAULT_RANGE, points: int = DEFAULT_POINTS,
                     nominal: float | None = None) -> np.ndarray:
    """``points`` equally spaced values over ``value_range`` (ends included), plus the nominal if it is not one.

    The nominal must lie inside the range (the band grows from it).
    """
    lo, hi = (float(v) for v in value_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise OptionError("range", f"a sensitivity range needs low < high, got {list(value_range)!r}")
    if not (isinstance(points, (int, np.integer)) and points >= 3):
        raise OptionError("points", f"a sensitivity curve needs at least 3 points, got {points!r}")
    x = np.linspace(lo, hi, int(points))
    if nominal is not None:
        c = float(nominal)
        if not lo <= c <= hi:
            raise OptionError("range", f"the range [{lo:g}, {hi:g}] must contain the nominal value {c:g}",
                              f"a range around {c:g}")
        if np.min(np.abs(x - c)) > 1e-12 * max(1.0, abs(c)):
            x = np.sort(np.append(x, c))
        else:
            x[np.argmin(np.abs(x - c))] = c
    return x


# ============================================================================= distributions
DISTRIBUTIONS = ("uniform", "normal", "fixed")


@dataclass(frozen=True)
class Distribution:
    """A seeded distribution of one plant parameter in a Monte Carlo.

    ``kind = "uniform"`` on [low, high]; ``"normal"`` (mean, std), truncated to
    [low, high] when given and always to the parameter's domain (sampled by
    the inverse CDF, so that the first plants do not change when N grows);
    ``"fixed"``: every plant gets ``value``.
    """

    kind: Literal["uniform", "normal", "fixed"]
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    value: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in DISTRIBUTIONS:
            raise OptionError("dist", f"distribution kind must be one of {DISTRIBUTIONS}, got {self.kind!r}")
        need = {"uniform": ("low", "high"), "normal": ("mean", "std"), "fixed": ("value",)}[self.kind]
        allowed = {"uniform": ("low", "high"), "normal": ("mean", "std", "low", "high"), "fixed": ("value",)}[self.kind]
        for k in ("low", "high", "mean", "std", "value"):
            v = getattr(self, k)
            if k in need and v is None:
                raise OptionError(k, f"a {self.kind} distribution needs {k!r}", f"{', '.join(need)}")
            if v is not None and k not in allowed:
                raise OptionError(k, f"a {self.kind} distribution takes no {k!r}", f"{', '.join(allowed)}")
            if v is not None and not np.isfinite(float(v)):
                raise OptionError(k, f"{k} must be finite, got {v!r}")
        if self.low is not None and self.high is not None and not float(self.low) < float(self.high):
            raise OptionError("high", f"need low < high, got low = {self.low!r}, high = {self.high!r}")
        if self.kind == "normal" and not self._value("std") > 0:
            raise OptionError("std", f"std must be > 0, got {self.std!r}")

    def _value(self, name: str) -> float:
        """A field this kind needs, as a float (``__post_init__`` has checked that it is given)."""
        v = getattr(self, name)
        if v is None:
            raise OptionError(name, f"a {self.kind} distribution needs {name!r}")
        return float(v)

    def bounds(self, kind: ParameterKind) -> tuple[float, float]:
        """The support: [low, high] (uniform) or the truncation, inside the parameter's domain."""
        lo = kind.low if self.low is None else max(kind.low, float(self.low))
        hi = kind.high if self.high is None else min(kind.high, float(self.high))
        return lo, hi

    def check(self, kind: ParameterKind) -> None:
        """Raise OptionError when the distribution leaves the parameter's domain."""
        if self.kind == "fixed":
            if not kind.contains(self._value("value")):
                raise OptionError("value", f"{kind.name} = {self.value!r} is outside its domain {kind.domain_text()}")
            return
        if self.kind == "uniform":
            if not (kind.low <= self._value("low") and self._value("high") <= kind.high):
                raise OptionError("low", f"[{self.low:g}, {self.high:g}] leaves the domain {kind.domain_text()} "
                                  f"of {kind.name}")
            return
        lo, hi = self.bounds(kind)
        if not lo < hi:
            raise OptionError("low", f"the truncation [{lo:g}, {hi:g}] of {kind.name} is empty")
        mean, std = self._value("mean"), self._value("std")
        a, b = (0.5 * math.erfc(-(v - mean) / (std * math.sqrt(2.0))) for v in (lo, hi))  # the normal's CDF
        if not b - a > 1e-9:
            raise OptionError("mean", f"the normal({self.mean:g}, {self.std:g}) has no mass inside "
                              f"[{lo:g}, {hi:g}] (the domain of {kind.name})")

    def sample(self, rng: np.random.Generator, shape, kind: ParameterKind) -> np.ndarray:
        """Draw an array of ``shape`` (each entry independent)."""
        if self.kind == "fixed":
            return np.full(shape, self._value("value"))
        if self.kind == "uniform":
            return rng.uniform(self._value("low"), self._value("high"), size=shape)
        from scipy.special import ndtr, ndtri

        lo, hi = self.bounds(kind)
        mean, std = self._value("mean"), self._value("std")
        a, b = ndtr((lo - mean) / std), ndtr((hi - mean) / std)
        u = a + (b - a) * rng.random(size=shape)
        x = mean + std * ndtri(u)
        return np.clip(x, np.nextafter(lo, hi) if kind.low_open else lo, np.nextafter(hi, lo) if kind.high_open else hi)


def _stream(seed: int, label: str) -> np.random.Generator:
    """An independent stream per parameter (its draws do not depend on the other parameters or their order)."""
    return np.random.default_rng([int(seed), zlib.crc32(label.encode())])


def draw_plants(distributions: Mapping[str, Distribution | float], n: int, seed: int, arm: Arm,
                base: Perturbation | None = None) -> tuple[list[Perturbation], pd.DataFrame]:
    """N Monte Carlo plants: ``base`` with each parameter drawn from its distribution; every plant its own noise seed.

    Parameters
    ----------
    distributions : mapping
        Parameter name (:func:`plant_parameter`) -> :class:`Distribution` (or a
        number: fixed).  A vector parameter (``dtheta0``: one per joint, ...)
        draws each entry independently.
    n : int
        Number of plants (>= 1).
    seed : int
        Seed of everything drawn (>= 0): plant i is the same whatever N, and
        whatever the other parameters.
    arm : Arm
        The nominal arm (sizes, the first-mode layout).
    base : Perturbation, optional
        The plant the draws start from (default: nominal).

    Returns
    -------
    (list of Perturbation, DataFrame)
        The plants, and the drawn values (one row per plant: ``plant``, one
        column per drawn value, ``seed`` the plant's noise seed).
    """
    import pandas as pd

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise OptionError("n", f"a Monte Carlo needs n >= 1 plants, got {n!r}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise OptionError("seed", f"the Monte Carlo seed must be an integer >= 0, got {seed!r}")
    base = base if base is not None else Perturbation()
    params = []
    for name, dist in distributions.items():
        p = plant_parameter(name, arm)
        d = dist if isinstance(dist, Distribution) else Distribution("fixed", value=float(dist))
        d.check(p.kind)
        params.append((p, d))
    cols: dict[str, np.ndarray] = {"plant": np.arange(int(n))}
    values = []
    for p, d in params:
        k = p.size(arm)
        v = d.sample(_stream(seed, p.name), (int(n), k), p.kind)
        values.append(v)
        for j, c in enumerate(p.columns(arm)):
            cols[c] = v[:, j]
    seeds = _stream(seed, "noise seed").integers(0, 2**31 - 1, size=int(n))
    cols["seed"] = seeds
    plants = []
    for i in range(int(n)):
        pert = replace(base, seed=int(seeds[i]))
        for (p, _), v in zip(params, values):
            pert = p.apply(pert, v[i] if v.shape[1] > 1 else v[i, 0], arm)
        plants.append(pert)
    return plants, pd.DataFrame(cols)


def curve_plants(parameter: PlantParameter, values, arm: Arm, base: Perturbation | None = None) -> list[Perturbation]:
    """The plants of a sensitivity curve: ``base`` with the parameter at each value."""
    base = base if base is not None else Perturbation()
    return [parameter.apply(base, float(v), arm) for v in np.asarray(values, float)]


def map_plants(x: PlantParameter, y: PlantParameter, x_values, y_values, arm: Arm,
               base: Perturbation | None = None) -> list[Perturbation]:
    """The plants of a 2-D map, row-major: plant ``i * len(y_values) + j`` is (x_values[i], y_values[j])."""
    base = base if base is not None else Perturbation()
    return [y.apply(x.apply(base, float(a), arm), float(b), arm) for a in np.asarray(x_values, float)
            for b in np.asarray(y_values, float)]


# ============================================================================= runs
def plant_row(summary: RunSummary) -> dict:
    """One plant's run as plain data: status, the residuals (m) and the checks (the robustness tables' row)."""
    m = summary.metrics
    rms = m.residual_rms_tip
    row = {"status": summary.status, "residual_peak_m": m.residual_peak,
           "residual_rms_m": float(np.max(rms)) if rms.size and np.all(np.isfinite(rms)) else float("nan")}
    for i, v in enumerate(m.residual_peak_tip, 1):
        row[f"residual_peak_tip{i}_m"] = float(v)
    row["final_error_rad"] = m.final_joint_error
    row["sampled_spectral_radius"] = m.sampled_spectral_radius
    row["blowup_time_s"] = summary.blowup_time
    row["valid"] = bool(m.valid)
    row["warning_codes"] = join_codes(m.warnings)
    return row



@dataclass(frozen=True, eq=False)
class PlantRuns:
    """One plan's runs on a list of plants: a table with one :func:`plant_row` per plant, in plant order."""

    table: pd.DataFrame

    @classmethod
    def from_rows(cls, rows: Sequence[Mapping]) -> "PlantRuns":
        """From :func:`plant_row` dicts (or their JSON: None for NaN)."""
        import pandas as pd

        df = pd.DataFrame([dict(r) for r in rows])
        for c in ("status", "residual_peak_m", "residual_rms_m"):
            if c not in df.columns:
                df[c] = "failed" if c == "status" else float("nan")
        for c in df.columns:
            if c not in ("status", "warning_codes", "valid"):
                df[c] = [as_float(v) for v in df[c]]
        return cls(df.reset_index(drop=True))

    @classmethod
    def from_summaries(cls, summaries: Sequence[RunSummary]) -> "PlantRuns":
        """From :class:`RunSummary` objects."""
        return cls.from_rows([plant_row(s) for s in summaries])

    def __len__(self) -> int:
        return len(self.table)

    @property
    def status(self) -> np.ndarray:
        """Each run's status (:data:`~flexopt.simulation.closed_loop.SIMULATION_STATUSES`)."""
        return self.table["status"].to_numpy(dtype=object) if len(self) else np.zeros(0, dtype=object)

    @property
    def failed(self) -> np.ndarray:
        """True where the run did not succeed (its residual counts as +inf)."""
        return self.status != "success"

    def residual(self, measure: str = "peak") -> np.ndarray:
        """The residual (m) of each plant: ``measure`` "peak" or "rms"; +inf where the run failed."""
        if measure not in RESIDUAL_MEASURES:
            raise ValueError(f"measure must be one of {RESIDUAL_MEASURES}, got {measure!r}")
        if not len(self):
            return np.zeros(0)
        v = self.table[f"residual_{measure}_m"].to_numpy(dtype=float).copy()
        v[self.failed | ~np.isfinite(v)] = np.inf
        return v


def empirical_quantile(values, q: float) -> float:
    """The empirical q-quantile (inverted CDF: a sample, no interpolation; +inf samples allowed); NaN when empty."""
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return float("nan")
    return float(np.quantile(v, q, method="inverted_cdf"))


@dataclass(frozen=True, eq=False)
class RobustnessResult:
    """The shared contract of the robustness results: one plan on many plants, against a reference.

    Attributes
    ----------
    runs : PlantRuns
        The plan's runs, one per plant.
    reference : PlantRuns or None
        The reference plan (the rigid computed torque at the same t_f) on the
        SAME plants, for the percentage residual vibration.
    tolerance_pct : float
        Relative tolerance, % of the reference's residual on the same plant.
    tolerance_m : float or None
        Absolute tolerance on the residual (m).
    labels : dict
        What the runs are (planner, t_f, ...): the first columns of :meth:`to_frame`.

    Every result has ``kind``, ``n_plants``, ``n_failed``, ``outcomes``,
    :meth:`residual` and :meth:`percent` (per plant), :meth:`to_frame` (one
    row per plant) and :meth:`summary` (one flat dict: the summary-table row).
    """

    runs: PlantRuns
    reference: PlantRuns | None = None
    tolerance_pct: float = DEFAULT_TOLERANCE_PCT
    tolerance_m: float | None = None
    labels: dict = field(default_factory=dict)

    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        if self.reference is not None and len(self.reference) != len(self.runs):
            raise ValueError(f"the reference has {len(self.reference)} runs for {len(self.runs)} plants")
        if not (np.isfinite(self.tolerance_pct) and self.tolerance_pct > 0):
            raise OptionError("tolerance_pct", f"tolerance_pct must be > 0, got {self.tolerance_pct!r}")
        if self.tolerance_m is not None and not (np.isfinite(self.tolerance_m) and self.tolerance_m > 0):
            raise OptionError("tolerance_mm", f"the absolute tolerance must be > 0, got {self.tolerance_m!r}")

    @property
    def n_plants(self) -> int:
        """Number of plants."""
        return len(self.runs)

    @property
    def n_failed(self) -> int:
        """Plants whose run did not succeed (counted, never dropped)."""
        return int(np.sum(self.runs.failed))

    @property
    def outcomes(self) -> dict[str, int]:
        """Number of runs per status."""
        st = self.runs.status
        return {s: int(np.sum(st == s)) for s in dict.fromkeys(st)}

    def residual(self, measure: str = "peak") -> np.ndarray:
        """The plan's residual per plant (m; +inf where it failed)."""
        return self.runs.residual(measure)

    def percent(self, measure: str = "peak") -> np.ndarray:
        """100 x residual / the reference's residual on the same plant (NaN without a usable reference run)."""
        r = self.runs.residual(measure)
        if self.reference is None:
            return np.full(r.shape, np.nan)
        ref = self.reference.residual(measure)
        with np.errstate(divide="ignore", invalid="ignore"):
            pct = 100.0 * r / ref
        pct[~np.isfinite(ref) | (ref <= 0)] = np.nan
        pct[np.isinf(r) & np.isfinite(ref)] = np.inf
        return pct

    def plant_columns(self) -> pd.DataFrame:
        """The plants' parameter values (one row per plant)."""
        import pandas as pd

        return pd.DataFrame(index=range(self.n_plants))

    def to_frame(self) -> pd.DataFrame:
        """One row per plant: the labels, the plant's parameters, the run's row, the reference's residuals and
        the percentages."""
        import pandas as pd

        df = self.plant_columns().reset_index(drop=True)
        for k, v in reversed(list(self.labels.items())):
            df.insert(0, k, v)
        df = pd.concat([df, self.runs.table.reset_index(drop=True)], axis=1)
        df["reference_status"] = self.reference.status if self.reference is not None else None
        for mea in RESIDUAL_MEASURES:
            df[f"reference_{mea}_m"] = (self.reference.table[f"residual_{mea}_m"].to_numpy(float)
                                        if self.reference is not None else np.nan)
        for mea in RESIDUAL_MEASURES:
            df[f"pct_{mea}"] = self.percent(mea)
        df["tolerance_pct"] = self.tolerance_pct
        df["tolerance_mm"] = np.nan if self.tolerance_m is None else 1e3 * self.tolerance_m
        return df

    def _common(self) -> dict:
        return {**self.labels, "analysis": self.kind, "n_plants": self.n_plants, "n_failed": self.n_failed,
                "outcomes": ", ".join(f"{k} {v}" for k, v in self.outcomes.items()),
                "tolerance_pct": self.tolerance_pct,
                "tolerance_mm": None if self.tolerance_m is None else 1e3 * self.tolerance_m}

    def summary(self) -> dict:
        """One flat dict of the result's figures."""
        return self._common()


@dataclass(frozen=True, eq=False)
class SensitivityCurve(RobustnessResult):
    """The residual against one plant parameter (``values``, ascending), with its insensitivity bands.

    :meth:`band` is :func:`flexopt.numerics.bands.sampled_band` of the
    percentage (``relative=True``, tolerance ``tolerance_pct``) or of the
    residual itself (tolerance ``tolerance_m``), around ``nominal``.
    """

    parameter: str = ""
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nominal: float = 1.0

    kind: ClassVar[str] = "sensitivity"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "values", np.asarray(self.values, float).reshape(-1))
        if self.values.size != self.n_plants:
            raise ValueError(f"{self.values.size} values for {self.n_plants} runs")

    def plant_columns(self) -> pd.DataFrame:
        """``parameter`` (its name) and ``value``."""
        import pandas as pd

        return pd.DataFrame({"parameter": self.parameter, "value": self.values, "nominal": self.nominal})

    def band(self, relative: bool = True, measure: str = "peak") -> Band:
        """The insensitivity band around the nominal (relative: percentage <= tolerance_pct; else residual <=
        tolerance_m, an empty band without an absolute tolerance)."""
        if relative:
            y, tol = self.percent(measure), self.tolerance_pct
        else:
            if self.tolerance_m is None:
                return Band(float("nan"), float("nan"))
            y, tol = self.residual(measure), self.tolerance_m
        return sampled_band(self.values, y, tol, self.nominal)

    def width(self, relative: bool = True, measure: str = "peak") -> float:
        """Width of :meth:`band` (in the parameter's units; 0 when the nominal is out of tolerance)."""
        return self.band(relative, measure).width

    def at_nominal(self, measure: str = "peak") -> tuple[float, float]:
        """(residual (m), percentage) at the nominal value."""
        i = int(np.argmin(np.abs(self.values - self.nominal)))
        return float(self.residual(measure)[i]), float(self.percent(measure)[i])

    def summary(self) -> dict:
        """Parameter, nominal, the residual there, and the relative and absolute bands (edges, width, clipped)."""
        res, pct = self.at_nominal()
        out = {**self._common(), "parameter": self.parameter, "nominal": self.nominal,
               "range_low": float(self.values[0]), "range_high": float(self.values[-1]),
               "residual_nominal_mm": 1e3 * res, "pct_nominal": pct}
        for tag, relative in (("pct", True), ("abs", False)):
            b = self.band(relative)
            ok = not (tag == "abs" and self.tolerance_m is None)
            out.update({f"band_{tag}_low": b.low if ok else None, f"band_{tag}_high": b.high if ok else None,
                        f"width_{tag}": b.width if ok else None,
                        f"clipped_{tag}": (b.low_clipped or b.high_clipped) if ok else None})
        return out


@dataclass(frozen=True, eq=False)
class SensitivityMap(RobustnessResult):
    """The residual over a 2-D grid of two plant parameters; plant ``i * len(y) + j`` is (x[i], y[j])."""

    x_parameter: str = ""
    y_parameter: str = ""
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nominal: tuple[float, float] = (1.0, 1.0)

    kind: ClassVar[str] = "map"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "x", np.asarray(self.x, float).reshape(-1))
        object.__setattr__(self, "y", np.asarray(self.y, float).reshape(-1))
        if self.x.size * self.y.size != self.n_plants:
            raise ValueError(f"a {self.x.size} x {self.y.size} grid for {self.n_plants} runs")

    def grid(self, values: np.ndarray) -> np.ndarray:
        """Per-plant values as the (len(x), len(y)) grid."""
        return np.asarray(values).reshape(self.x.size, self.y.size)

    def plant_columns(self) -> pd.DataFrame:
        """``x_parameter``, ``x``, ``y_parameter``, ``y``, and the nominal point ``x_nominal``, ``y_nominal``."""
        import pandas as pd

        X, Y = np.meshgrid(self.x, self.y, indexing="ij")
        return pd.DataFrame({"x_parameter": self.x_parameter, "x": X.reshape(-1), "y_parameter": self.y_parameter,
                             "y": Y.reshape(-1), "x_nominal": self.nominal[0], "y_nominal": self.nominal[1]})

    def summary(self) -> dict:
        """The residual at the nominal point and the fraction of the grid within each tolerance."""
        r, p = self.residual(), self.percent()
        i = int(np.argmin(np.abs(self.x - self.nominal[0])))
        j = int(np.argmin(np.abs(self.y - self.nominal[1])))
        k = i * self.y.size + j
        return {**self._common(), "x_parameter": self.x_parameter, "y_parameter": self.y_parameter,
                "grid": f"{self.x.size} x {self.y.size}", "residual_nominal_mm": 1e3 * float(r[k]),
                "pct_nominal": float(p[k]), "fraction_within_pct": float(np.mean(p <= self.tolerance_pct)),
                "fraction_within_abs": None if self.tolerance_m is None else float(np.mean(r <= self.tolerance_m))}


def _empty_frame() -> pd.DataFrame:
    """An empty DataFrame (pandas is imported on first use, not with the module)."""
    import pandas as pd

    return pd.DataFrame()


@dataclass(frozen=True, eq=False)
class MonteCarloResult(RobustnessResult):
    """The residual over N plants drawn from declared distributions (``draws``: one row per plant)."""

    draws: pd.DataFrame = field(default_factory=_empty_frame)

    kind: ClassVar[str] = "monte_carlo"

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.draws) != self.n_plants:
            raise ValueError(f"{len(self.draws)} draws for {self.n_plants} runs")

    def plant_columns(self) -> pd.DataFrame:
        """The drawn values (``plant``, one column per drawn value, ``seed``)."""
        return self.draws.reset_index(drop=True)

    def statistics(self, measure: str = "peak", relative: bool = False) -> dict:
        """median, p90, p99, max of the residual (m) or the percentage, and the fraction above its tolerance."""
        v = self.percent(measure) if relative else self.residual(measure)
        tol = self.tolerance_pct if relative else self.tolerance_m
        used = v[~np.isnan(v)]
        out: dict[str, float | None] = {q: empirical_quantile(used, x)
                                        for q, x in (("median", 0.5), ("p90", 0.9), ("p99", 0.99))}
        out["max"] = float(np.max(used)) if used.size else float("nan")
        out["fraction_above"] = (float(np.mean(used > tol)) if used.size else float("nan")) if tol is not None else None
        return out

    def summary(self) -> dict:
        """N, failures, the quantiles of the residual (mm) and of the percentage, the fractions above tolerance."""
        out = self._common()
        a, p = self.statistics(), self.statistics(relative=True)
        for q in ("median", "p90", "p99", "max"):
            out[f"{q}_mm"] = 1e3 * a[q]
        out["fraction_above_abs"] = a["fraction_above"]
        for q in ("median", "p90", "p99", "max"):
            out[f"{q}_pct"] = p[q]
        out["fraction_above_pct"] = p["fraction_above"]
        out["n_reference_failed"] = (int(np.sum(self.reference.failed)) if self.reference is not None else None)
        return out


# ============================================================================= running
def _run(loop: ClosedLoop, plant: ArmModel, perts: list[Perturbation], mapper, chunk_size: int,
         stability: bool) -> PlantRuns:
    from .prepared import run_plants

    if mapper is None:
        return PlantRuns.from_summaries(loop.summaries(plant, perts, stability))
    return PlantRuns.from_summaries(run_plants(loop, plant.arm, perts, mapper=mapper, chunk_size=chunk_size,
                                               stability=stability))


def sensitivity_curve(loop: ClosedLoop, plant: ArmModel, parameter: str, values=None, *,
                      reference: ClosedLoop | None = None, base: Perturbation | None = None,
                      value_range: Sequence[float] | None = None, points: int = DEFAULT_POINTS,
                      tolerance_pct: float = DEFAULT_TOLERANCE_PCT, tolerance_m: float | None = None,
                      mapper: Callable | None = None, chunk_size: int = 50, stability: bool = True,
                      labels: dict | None = None) -> SensitivityCurve:
    """The plan ``loop`` (and the ``reference``) on ``base`` with ``parameter`` over ``values``.

    ``values`` default: :func:`sensitivity_grid` of ``value_range`` (default
    the parameter's, 0.6-1.4 for a scale) with ``points`` points and the
    nominal.  ``mapper``: a ``map`` for chunks of plants (a process pool's;
    default: serially in this process).
    """
    arm = plant.arm
    p = plant_parameter(parameter, arm, sensitivity=True)
    base = base if base is not None else Perturbation()
    nominal = p.nominal(base, arm)
    if values is None:
        rng = value_range if value_range is not None else p.kind.default_range
        if rng is None:
            raise OptionError("range", f"{p.name} has no default range: give value_range ({p.kind.unit})")
        values = sensitivity_grid(rng, points, nominal)
    values = np.asarray(values, float)
    perts = curve_plants(p, values, arm, base)
    runs = _run(loop, plant, perts, mapper, chunk_size, stability)
    ref = _run(reference, plant, perts, mapper, chunk_size, stability) if reference is not None else None
    return SensitivityCurve(runs, ref, tolerance_pct, tolerance_m, dict(labels or {}), parameter=p.name,
                            values=values, nominal=nominal)


def sensitivity_map(loop: ClosedLoop, plant: ArmModel, x: str = "EI_scale", y: str = "m_tip_scale",
                    x_values=None, y_values=None, *, reference: ClosedLoop | None = None,
                    base: Perturbation | None = None, points: int = 9, tolerance_pct: float = DEFAULT_TOLERANCE_PCT,
                    tolerance_m: float | None = None, mapper: Callable | None = None, chunk_size: int = 50,
                    stability: bool = True, labels: dict | None = None) -> SensitivityMap:
    """The plan on the grid ``x_values`` x ``y_values`` of two parameters (default each: its range, ``points``)."""
    arm = plant.arm
    base = base if base is not None else Perturbation()
    px, py = plant_parameter(x, arm, sensitivity=True), plant_parameter(y, arm, sensitivity=True)
    nx, ny = px.nominal(base, arm), py.nominal(base, arm)
    ranges = []
    for p, v in ((px, x_values), (py, y_values)):
        rng = p.kind.default_range
        if v is None and rng is None:
            raise OptionError("range", f"{p.name} has no default range: give its values ({p.kind.unit})")
        ranges.append(rng if rng is not None else DEFAULT_RANGE)  # (a range is used only when its values are not given)
    xs = sensitivity_grid(ranges[0], points, nx) if x_values is None else x_values
    ys = sensitivity_grid(ranges[1], points, ny) if y_values is None else y_values
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    perts = map_plants(px, py, xs, ys, arm, base)
    runs = _run(loop, plant, perts, mapper, chunk_size, stability)
    ref = _run(reference, plant, perts, mapper, chunk_size, stability) if reference is not None else None
    return SensitivityMap(runs, ref, tolerance_pct, tolerance_m, dict(labels or {}), x_parameter=px.name,
                          y_parameter=py.name, x=xs, y=ys, nominal=(nx, ny))


def monte_carlo(loop: ClosedLoop, plant: ArmModel, distributions: Mapping[str, Distribution | float], n: int,
                seed: int = 0, *, reference: ClosedLoop | None = None, base: Perturbation | None = None,
                tolerance_pct: float = DEFAULT_TOLERANCE_PCT, tolerance_m: float | None = None,
                mapper: Callable | None = None, chunk_size: int = 25, stability: bool = True,
                labels: dict | None = None) -> MonteCarloResult:
    """The plan (and the ``reference``) on ``n`` plants drawn by :func:`draw_plants` (seeded)."""
    perts, draws = draw_plants(distributions, n, seed, plant.arm, base)
    runs = _run(loop, plant, perts, mapper, chunk_size, stability)
    ref = _run(reference, plant, perts, mapper, chunk_size, stability) if reference is not None else None
    return MonteCarloResult(runs, ref, tolerance_pct, tolerance_m, dict(labels or {}), draws=draws)
