"""Joint limits of a reference (torque, velocity, acceleration, jerk) and the continuity of its samples.

:class:`JointLimits` declares the bounds once; the study's ``[limits]`` section
builds it (:class:`flexopt.studies.specs.LimitsSpec`) and every consumer (the
export checks here, constrained planners) reads the same object.  Each bound
is symmetric, ``|x_i(t)| <= limit_i``, one number for every joint or one per
joint, None when not declared (:data:`LIMIT_KINDS`):

==================  =====================================  ===========
kind                quantity                               unit
==================  =====================================  ===========
``torque``          u_ff,i, the Eq. (10) feedforward       N m
``velocity``        theta_d,i'                             rad/s
``acceleration``    theta_d,i''                            rad/s^2
``jerk``            theta_d,i'''                           rad/s^3
==================  =====================================  ===========

Two checks on samples at times t_k (what a controller would receive):

* :func:`first_limit_violation`: the earliest sample k (and, at that sample,
  the first kind in :data:`LIMIT_KINDS` order, then the first joint) with
  ``|x_{k,i}| > limit_i``.
* :func:`first_jump`: continuity.  For a sampled signal x with sampled
  derivative x' (both at the same t_k), the step between two samples must be
  explained by the derivative:

      |x_{k+1,i} - x_{k,i}| <= (1 + margin) (t_{k+1} - t_k) B_i + floor_i,
      B_i = max_k |x'_{k,i}|,   floor_i = 1e-6 max_k |x_{k,i}|

  (the mean-value theorem with the largest sampled derivative; ``margin``
  covers a peak of |x'| between samples; ``floor`` the round-off of stored
  values).  A file that passes both checks
  has no jump larger than the declared limits allow: e.g. |Δθ_i| <=
  (1 + margin) Ts v_max,i.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..diagnostics import OptionError

__all__ = ["JointLimits", "LIMIT_KINDS", "LIMIT_UNITS", "LimitViolation", "Jump", "first_limit_violation",
           "first_jump", "CONTINUITY_MARGIN", "CONTINUITY_FLOOR"]

#: the limit kinds, in the order they are checked and reported
LIMIT_KINDS = ("torque", "velocity", "acceleration", "jerk")
#: unit of each kind's quantity
LIMIT_UNITS = {"torque": "N m", "velocity": "rad/s", "acceleration": "rad/s^2", "jerk": "rad/s^3"}
#: default continuity margin (fraction of the derivative bound)
CONTINUITY_MARGIN = 0.05
#: round-off floor of the continuity check, relative to the channel's peak
CONTINUITY_FLOOR = 1e-6


def _bound(name: str, v):
    """None, or a positive finite float / tuple of them (broadcast to n joints by :meth:`JointLimits.vector`)."""
    if v is None:
        return None
    a = np.atleast_1d(np.asarray(v, dtype=float)) if not isinstance(v, str) else np.array([np.nan])
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise OptionError(name, f"JointLimits.{name} must be a positive number or a list of positive numbers "
                          f"(one per joint), got {v!r}", f"a {LIMIT_UNITS[name]} bound > 0, or one per joint")
    return float(a[0]) if np.ndim(v) == 0 else tuple(float(x) for x in a)


@dataclass(frozen=True)
class JointLimits:
    """Symmetric per-joint bounds |x_i| <= limit_i (see the module docstring); validated on construction.

    Parameters
    ----------
    torque, velocity, acceleration, jerk : None, float or sequence of float
        One bound for every joint or one per joint (N m, rad/s, rad/s^2,
        rad/s^3); None: not limited.

    Raises
    ------
    OptionError
        Naming the kind, for a bound that is not a positive finite number.
    """

    torque: float | tuple[float, ...] | None = None
    velocity: float | tuple[float, ...] | None = None
    acceleration: float | tuple[float, ...] | None = None
    jerk: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for kind in LIMIT_KINDS:
            object.__setattr__(self, kind, _bound(kind, getattr(self, kind)))

    @property
    def kinds(self) -> tuple[str, ...]:
        """The declared kinds, in :data:`LIMIT_KINDS` order."""
        return tuple(k for k in LIMIT_KINDS if getattr(self, k) is not None)

    def vector(self, kind: str, n: int) -> np.ndarray:
        """The bound of ``kind`` for each of n joints, (n,); +inf when not declared.

        Raises
        ------
        OptionError
            When a per-joint list does not have n entries.
        """
        v = getattr(self, kind)
        if v is None:
            return np.full(n, np.inf)
        a = np.atleast_1d(np.asarray(v, float))
        if a.size == 1 and np.ndim(v) == 0:
            return np.full(n, float(a[0]))
        if a.size != n:
            raise OptionError(kind, f"JointLimits.{kind} has {a.size} entries, the arm has {n} joints",
                              f"one value or {n} values")
        return a.copy()

    def check_sizes(self, n: int) -> None:
        """Raise :class:`OptionError` when a per-joint list does not fit n joints."""
        for kind in LIMIT_KINDS:
            self.vector(kind, n)


@dataclass(frozen=True)
class LimitViolation:
    """The first sample beyond a limit: ``kind``, sample ``index`` at time ``t`` (s), ``joint`` (0-based),
    the sample's ``value``, the ``limit``, and how many samples violate any limit (``n_samples``) of ``total``."""

    kind: str
    index: int
    t: float
    joint: int
    value: float
    limit: float
    n_samples: int
    total: int

    @property
    def unit(self) -> str:
        """Unit of the quantity."""
        return LIMIT_UNITS[self.kind]

    def text(self, joint_names=None) -> str:
        """One sentence: time, joint, value and limit."""
        name = joint_names[self.joint] if joint_names is not None else f"joint{self.joint + 1}"
        q = {"torque": "torque u_ff", "velocity": "velocity theta'", "acceleration": "acceleration theta''",
             "jerk": "jerk theta'''"}[self.kind]
        return (f"t = {self.t:.6g} s (sample {self.index} of {self.total}), joint {self.joint + 1} {name!r}: "
                f"{q} = {self.value:.6g} {self.unit}, beyond the limit +-{self.limit:.6g} {self.unit}")


def first_limit_violation(t, values: Mapping[str, np.ndarray], limits: JointLimits) -> LimitViolation | None:
    """The earliest sample beyond ``limits`` (ties: :data:`LIMIT_KINDS` order, then joint), or None.

    ``values`` maps each kind to its samples (len(t), n); kinds without a
    declared limit are ignored, a declared kind missing from ``values`` is an
    error (KeyError).
    """
    t = np.asarray(t, float)
    bad_any = np.zeros(t.size, bool)
    first: tuple | None = None
    for order, kind in enumerate(limits.kinds):
        x = np.asarray(values[kind], float).reshape(t.size, -1)
        lim = limits.vector(kind, x.shape[1])
        bad = ~(np.abs(x) <= lim[None, :])  # NaN counts as a violation
        rows = np.flatnonzero(bad.any(axis=1))
        bad_any |= bad.any(axis=1)
        if rows.size:
            k = int(rows[0])
            j = int(np.flatnonzero(bad[k])[0])
            cand = (k, order, kind, j, float(x[k, j]), float(lim[j]))
            if first is None or cand[:2] < first[:2]:
                first = cand
    if first is None:
        return None
    k, _, kind, j, v, lim = first
    return LimitViolation(kind, k, float(t[k]), j, v, lim, int(bad_any.sum()), int(t.size))


@dataclass(frozen=True)
class Jump:
    """The first step between samples k and k+1 that the derivative does not explain (see the module docstring).

    ``channel`` and ``derivative`` name the signal and its derivative,
    ``joint`` is 0-based, ``change`` = x_{k+1} - x_k, ``allowed`` the bound
    (1 + margin) dt B + floor, ``bound`` B = max |x'| (derivative units).
    """

    channel: str
    derivative: str
    unit: str
    derivative_unit: str
    index: int
    t0: float
    t1: float
    joint: int
    change: float
    allowed: float
    bound: float
    margin: float

    def text(self, joint_names=None) -> str:
        """One sentence: where, which joint, the step and what the derivative allows."""
        name = joint_names[self.joint] if joint_names is not None else f"joint{self.joint + 1}"
        dt = self.t1 - self.t0
        return (f"between t = {self.t0:.6g} s and {self.t1:.6g} s (samples {self.index}-{self.index + 1}), joint "
                f"{self.joint + 1} {name!r}: {self.channel} changes by {self.change:.6g} {self.unit}, allowed "
                f"{self.allowed:.6g} {self.unit} = (1 + {self.margin:g}) x max|{self.derivative}| "
                f"{self.bound:.6g} {self.derivative_unit} x {dt:.6g} s")


def first_jump(t, channels: Mapping[str, tuple], margin: float = CONTINUITY_MARGIN,
               floor: float = CONTINUITY_FLOOR) -> Jump | None:
    """The earliest step between samples that the sampled derivative does not explain, or None.

    ``channels`` maps a channel name to ``(x (len(t), n), dx (len(t), n),
    derivative name, unit of x, unit of dx)``.  Ties at the same step: the
    channels' order, then the joint.
    """
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    t = np.asarray(t, float)
    if t.size < 2:
        return None
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise ValueError("sample times must be strictly increasing")
    best = None
    for order, (name, (x, dx, dname, unit, dunit)) in enumerate(channels.items()):
        x = np.asarray(x, float).reshape(t.size, -1)
        dx = np.asarray(dx, float).reshape(t.size, -1)
        B = np.max(np.abs(dx), axis=0)
        fl = floor * np.max(np.abs(x), axis=0)
        change = np.diff(x, axis=0)
        allowed = (1.0 + margin) * dt[:, None] * B[None, :] + fl[None, :]
        bad = ~(np.abs(change) <= allowed)
        rows = np.flatnonzero(bad.any(axis=1))
        if rows.size:
            k = int(rows[0])
            j = int(np.flatnonzero(bad[k])[0])
            if best is None or (k, order) < best[0]:
                best = ((k, order), Jump(name, dname, unit, dunit, k, float(t[k]), float(t[k + 1]), j,
                                         float(change[k, j]), float(allowed[k, j]), float(B[j]), float(margin)))
    return None if best is None else best[1]
