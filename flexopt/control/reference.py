"""A desired source's Eq. (10) feedforward and desired tip deflection, stored compactly for later sampling.

A closed-loop run stores, next to its joint trajectory (PPoly data, exact), a
:class:`ReferenceFit` of the two signals the trajectory alone does not give:
the feedforward torque u_ff(t) of Eq. (10) and the desired tip deflections
w_i(L_i, t) = phi_i(L_i) Q_d,i(t) of the backward recursion (Eq. 11-12).  The
export (:mod:`flexopt.studies.export`) samples it at any controller rate
without integrating the recursion again.

Representation.  On each interval of the trajectory's breakpoints inside
[t0, tf] (where u_ff may have a kink, or a jump if Theta_d'' jumps), a
uniform grid of N_j + 1 nodes holds the 2n values (u_ff, w) taken from the
source itself (at an interior breakpoint, its one-sided value, 1e-9 (tf - t0)
inside the interval, so that a jump stays a jump); between the nodes they are
interpolated by the not-a-knot spline of degree :data:`REFERENCE_DEGREE` (5).
The spacing h (N_j = ceil(len_j / h), at least 8) is halved from
(tf - t0) / 16 until, at every midpoint of the grid, the spline differs from
the source by at most ``tol`` times that channel's peak (default
:data:`REFERENCE_TOL` = 1e-6), or the node budget :data:`MAX_NODES` is spent;
the error reached is measured and kept (``max_rel_error``; a dense check
finds at most ~1.2x the midpoint value).  Outside [t0, tf] the values are the
rest state's (``rest``: u_ff = h_r at rest, w = 0).

The default tolerance is measured by ``bench/export_bench.py``: on the
Table-1 arm (2 modes per link) the quintic at t_f = 5 s and the optimal
polynomial at 3 s need h = 10 ms for 1e-6 (513 nodes, 34 kB of JSON, against
the ~19 000 numbers of the recursion's dense solution), and the closed loop
on 1 kHz samples of the fit reproduces the residual of the closed loop on the
recursion to 1.3e-7 (relative) on the nominal and the paper's disturbed
plant (1e-4: 1.8e-5; 1e-8: 1.2e-10, twice the size).  The nodes are stored
with 12 significant digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline

__all__ = ["ReferenceFit", "ReferencePiece", "fit_reference", "REFERENCE_DEGREE", "REFERENCE_TOL", "MAX_NODES"]

REFERENCE_DEGREE = 5
REFERENCE_TOL = 1e-6
MAX_NODES = 20_000
_MIN_INTERVALS = 8
_DIGITS = 12


@dataclass(frozen=True, eq=False)
class ReferencePiece:
    """One interval [a, b] of the fit: ``values`` (N + 1, 2n) at the uniform nodes a + (b - a) i / N."""

    a: float
    b: float
    values: np.ndarray
    _spline: object = field(default=None, init=False, repr=False)

    @property
    def nodes(self) -> np.ndarray:
        """The node times (N + 1,)."""
        return np.linspace(self.a, self.b, self.values.shape[0])

    @property
    def spline(self):
        """The interpolating spline (scipy BSpline) through the nodes."""
        if self._spline is None:
            k = min(REFERENCE_DEGREE, self.values.shape[0] - 1)
            object.__setattr__(self, "_spline", make_interp_spline(self.nodes, self.values, k=k))
        return self._spline


@dataclass(frozen=True, eq=False)
class ReferenceFit:
    """u_ff (Eq. 10) and the desired tip deflections of a source as piecewise splines (module docstring).

    Attributes
    ----------
    t0, tf : float
        Motion interval (s).
    n : int
        Joints (and links).
    pieces : tuple of ReferencePiece
        Consecutive intervals covering [t0, tf].
    rest : ndarray (2n,)
        (u_ff, w) at rest, used outside [t0, tf].
    tol : float
        Requested relative accuracy.
    max_rel_error : float
        Largest midpoint error measured, relative to each channel's peak.
    scale : ndarray (2n,)
        Each channel's peak |value| (the reference of ``max_rel_error``).
    """

    t0: float
    tf: float
    n: int
    pieces: tuple[ReferencePiece, ...]
    rest: np.ndarray
    tol: float
    max_rel_error: float
    scale: np.ndarray

    @property
    def n_nodes(self) -> int:
        """Stored nodes (all pieces)."""
        return sum(p.values.shape[0] for p in self.pieces)

    def _eval(self, t, nu: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros((t.size, 2 * self.n))
        if nu == 0:
            out[:] = self.rest
        inside = (t >= self.t0) & (t <= self.tf)
        ends = np.array([p.b for p in self.pieces])
        idx = np.minimum(np.searchsorted(ends, t, side="left"), len(self.pieces) - 1)
        for j, p in enumerate(self.pieces):
            m = inside & (idx == j)
            if m.any():
                out[m] = p.spline(t[m], nu)
        return out

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(u_ff (len(t), n) in N m, tip deflections w (len(t), n) in m) at the times ``t``."""
        y = self._eval(t, 0)
        return y[:, :self.n], y[:, self.n:]

    def derivative(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Time derivatives (u_ff' in N m/s, w' in m/s) of the fit, (len(t), n) each; zero outside [t0, tf]."""
        y = self._eval(t, 1)
        return y[:, :self.n], y[:, self.n:]

    def to_data(self) -> dict:
        """Plain JSON data (node values with 12 significant digits)."""
        def r(a):
            return [[float(f"{v:.{_DIGITS}g}") for v in row] for row in np.asarray(a, float)]
        return {"t0": self.t0, "tf": self.tf, "n": self.n, "degree": REFERENCE_DEGREE, "tol": self.tol,
                "max_rel_error": self.max_rel_error, "scale": self.scale.tolist(), "rest": self.rest.tolist(),
                "pieces": [{"a": p.a, "b": p.b, "values": r(p.values)} for p in self.pieces]}

    @classmethod
    def from_data(cls, d: dict) -> "ReferenceFit":
        """Inverse of :meth:`to_data`."""
        if int(d.get("degree", REFERENCE_DEGREE)) != REFERENCE_DEGREE:
            raise ValueError(f"reference of degree {d.get('degree')}, this flexopt reads degree {REFERENCE_DEGREE}")
        pieces = tuple(ReferencePiece(float(p["a"]), float(p["b"]), np.asarray(p["values"], float))
                       for p in d["pieces"])
        return cls(float(d["t0"]), float(d["tf"]), int(d["n"]), pieces, np.asarray(d["rest"], float),
                   float(d["tol"]), float(d["max_rel_error"]), np.asarray(d["scale"], float))


def _values(source, tip_deflection, t: np.ndarray) -> np.ndarray:
    d = source.desired(t)
    u = np.asarray(d.u_ff, float).reshape(t.size, -1)
    w = np.asarray(tip_deflection(np.asarray(d.Q, float).reshape(t.size, -1)), float).reshape(t.size, -1)
    return np.hstack([u, w])


def _intervals(source) -> list[tuple[float, float]]:
    t0, tf = float(source.t0), float(source.tf)
    traj = getattr(source, "trajectory", None)
    x = np.asarray(getattr(traj, "breakpoints", [t0, tf]), float)
    x = np.unique(np.concatenate([[t0, tf], x[(x > t0) & (x < tf)]]))
    keep = [x[0]]
    for v in x[1:]:
        if v - keep[-1] > 1e-9 * max(1.0, tf - t0):
            keep.append(v)
    keep[-1] = tf
    return list(zip(keep[:-1], keep[1:]))


def fit_reference(source, tip_deflection, tol: float = REFERENCE_TOL, max_nodes: int = MAX_NODES) -> ReferenceFit:
    """Fit u_ff (Eq. 10) and the desired tip deflections of a desired source (see the module docstring).

    Parameters
    ----------
    source
        A successful desired source: ``t0``, ``tf``, ``desired(t) -> DesiredMotion``
        and, optionally, ``trajectory`` (its breakpoints split the fit).
    tip_deflection : callable
        Q (k, ne) -> w (k, n), e.g. ``ArmModel.tip_deflection`` of the planning model.
    tol : float
        Relative midpoint accuracy per channel (fraction of the channel's peak).
    max_nodes : int
        Node budget; when it is reached the fit keeps the error it achieved.

    Returns
    -------
    ReferenceFit
    """
    if not (tol > 0 and max_nodes >= 2 * _MIN_INTERVALS):
        raise ValueError(f"need tol > 0 and max_nodes >= {2 * _MIN_INTERVALS}, got {tol!r}, {max_nodes!r}")
    t0, tf = float(source.t0), float(source.tf)
    spans = _intervals(source)
    rest = _values(source, tip_deflection, np.array([tf + 1.0]))[0]
    n = rest.size // 2
    h = (tf - t0) / 16
    best = None
    while True:
        counts = [max(_MIN_INTERVALS, math.ceil((b - a) / h - 1e-9)) for a, b in spans]
        if best is not None and sum(c + 1 for c in counts) > max_nodes:
            break
        pieces, mids = [], []
        eps = 1e-9 * (tf - t0)
        for (a, b), c in zip(spans, counts):
            nodes = np.linspace(a, b, c + 1)
            at = nodes.copy()
            if a > t0:
                at[0] += eps  # one-sided values at interior breakpoints
            if b < tf:
                at[-1] -= eps
            pieces.append(ReferencePiece(a, b, _values(source, tip_deflection, at)))
            mids.append(0.5 * (nodes[1:] + nodes[:-1]))
        true_mid = [_values(source, tip_deflection, m) for m in mids]
        scale = np.max([np.max(np.abs(np.vstack([p.values, y])), axis=0) for p, y in zip(pieces, true_mid)], axis=0)
        err = np.max([np.max(np.abs(p.spline(m) - y), axis=0) for p, m, y in zip(pieces, mids, true_mid)], axis=0)
        rel = float(np.max(np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), 0.0)))
        best = ReferenceFit(t0, tf, n, tuple(pieces), rest, float(tol), rel, scale)
        if rel <= tol:
            break
        h /= 2
    return best
