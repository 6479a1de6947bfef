"""Symbolic Lagrangian of a planar multi-link flexible arm (paper Sec. 2, Eq. 2-5): the test ORACLE.

The model the package runs is :mod:`flexopt.model.recursive` (link-by-link
recursion, polynomial cost).  This module derives the same kinetic and
potential energy independently, symbolically, and differentiates the
Lagrangian with sympy: its cost explodes with the number of links (3 links x
2 modes: about a minute, 4 x 2: over ten), so it serves as the independent
reference the tests compare the recursion against for n <= 3
(:mod:`flexopt.model.codegen` prints and compiles it).

Kinematics (De Luca & Siciliano 1991, small deflections)
-------------------------------------------------------
Link ``i`` is a beam along the x-axis of its frame ``F_i``; a point at abscissa
``x`` sits at ``(x, w_i(x))`` with ``w_i(x) = sum_j phi_ij(x) q_ij`` (Eq. 1).
The absolute angle of ``F_i`` is

    alpha_i = theta_1 + ... + theta_i + delta_1 + ... + delta_{i-1},
    delta_k = w_k'(L_k) = sum_j phi_kj'(L_k) q_kj,

i.e. each distal frame is rotated by the tip slope of the link before it, and
the origin of ``F_{i+1}`` is the deflected tip ``(L_i, w_i(L_i))`` of link ``i``.

Kinetic energy: the beam (distributed mass, including the ``w^2`` term of
the rotating deflection), the hub rotor of joint ``i`` (``J_hub,i`` spinning
with ``alpha_i``), and the tip load of link ``i`` (mass at the tip, rotary
inertia spinning with ``alpha_i + delta_i``).  Velocities are expressed in the
link's own frame, so the inertia matrix depends on the relative angles only.
Potential energy: ``Q^T K_ee Q / 2`` (added numerically, it is linear) and,
when enabled, gravity along ``-y`` of the base frame.

Parameter vector layout (``param_names``): per link ``i`` the scalars
``L, m, s1, s2, mt, Jt, Jh`` (``m = rho L``, ``s1 = int rho x``,
``s2 = int rho x^2``), per mode ``j`` the values ``e_j = int rho phi_j``,
``f_j = int rho x phi_j``, ``pL_j = phi_j(L)``, ``dL_j = phi_j'(L)``, then the
upper triangle of ``int rho phi_j phi_k``; finally ``g``.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp


@dataclass(frozen=True)
class SymbolicArm:
    """Symbolic M(q), h(q, q') and helpers for one arm structure (Eq. 2)."""

    n: int
    modes: tuple[int, ...]
    gravity: bool
    q: tuple[sp.Symbol, ...]
    qd: tuple[sp.Symbol, ...]
    p: tuple[sp.Symbol, ...]
    param_names: tuple[str, ...]
    M: sp.Matrix
    h: sp.Matrix
    V_gravity: sp.Expr
    tips: tuple[tuple[sp.Expr, sp.Expr], ...]

    @property
    def N(self) -> int:
        """Number of generalized coordinates n + n_e."""
        return len(self.q)


def _rot(a):
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, -s], [s, c]])


def derive(n: int, modes: tuple[int, ...], gravity: bool = False) -> SymbolicArm:
    """Derive M(q) and h(q, q') of Eq. (2) for ``n`` links with ``modes[i]`` modes each."""
    modes = tuple(int(m) for m in modes)
    if len(modes) != n or n < 1 or min(modes) < 1:
        raise ValueError(f"need n >= 1 links and >= 1 mode per link, got n={n}, modes={modes}")
    ne = sum(modes)
    N = n + ne
    q = sp.symbols(f"q0:{N}", real=True)
    qd = sp.symbols(f"qd0:{N}", real=True)

    names: list[str] = []
    syms: list[sp.Symbol] = []

    def par(name):
        s = sp.Symbol(f"p{len(syms)}", real=True)
        names.append(name)
        syms.append(s)
        return s

    links = []
    start = n
    for i, m in enumerate(modes):
        d = {k: par(f"{k}[{i}]") for k in ("L", "m", "s1", "s2", "mt", "Jt", "Jh")}
        d["e"] = [par(f"e[{i}][{j}]") for j in range(m)]
        d["f"] = [par(f"f[{i}][{j}]") for j in range(m)]
        d["pL"] = [par(f"pL[{i}][{j}]") for j in range(m)]
        d["dL"] = [par(f"dL[{i}][{j}]") for j in range(m)]
        Mb = [[None] * m for _ in range(m)]
        for j in range(m):
            for k in range(j, m):
                Mb[j][k] = Mb[k][j] = par(f"Mb[{i}][{j}][{k}]")
        d["Mb"] = sp.Matrix(Mb)
        d["idx"] = list(range(start, start + m))
        start += m
        links.append(d)
    g = par("g")

    def row(coeffs, idx):
        r = sp.zeros(1, N)
        for c, k in zip(coeffs, idx):
            r[0, k] += c
        return r

    S = sp.Matrix([[0, -1], [1, 0]])
    ey = sp.Matrix([0, 1])
    qv = sp.Matrix(q)
    M = sp.zeros(N, N)
    A = sp.zeros(2, N)          # velocity of the origin of F_i, in F_i
    B = sp.zeros(2, N)          # velocity of the previous link's tip, in its frame (set at the end of each link)
    galpha = sp.zeros(1, N)     # d(alpha_i)/dt = galpha q'
    alpha = sp.Integer(0)       # absolute angle of F_i (for gravity and tips)
    origin = sp.zeros(2, 1)     # origin of F_i in the base frame
    V = sp.Integer(0)
    tips = []
    for i, d in enumerate(links):
        if i == 0:
            galpha = row([1], [0])
            alpha = q[0]
        else:
            prev = links[i - 1]
            delta_prev = sum(c * q[k] for c, k in zip(prev["dL"], prev["idx"]))
            rel = q[i] + delta_prev
            A = _rot(rel).T * B
            galpha = galpha + row(prev["dL"], prev["idx"]) + row([1], [i])
            alpha = alpha + rel
        Qi = sp.Matrix([q[k] for k in d["idx"]])
        P = sp.zeros(len(d["idx"]), N)
        for r_, k in enumerate(d["idx"]):
            P[r_, k] = 1
        W0 = sum(c * qk for c, qk in zip(d["e"], Qi))
        WW = (Qi.T * d["Mb"] * Qi)[0, 0]
        E = row(d["e"], d["idx"])
        F = row(d["f"], d["idx"])
        Ax, Ay = A[0, :], A[1, :]

        def sym(a, b):
            return (a.T * b + b.T * a) / 2

        # beam: (1/2) int rho |v|^2 with v = (a_x - alpha' w, a_y + alpha' x + w')
        M += d["m"] * (Ax.T * Ax + Ay.T * Ay)
        M += -2 * W0 * sym(Ax, galpha)
        M += (WW + d["s2"]) * (galpha.T * galpha)
        M += P.T * d["Mb"] * P
        M += 2 * d["s1"] * sym(Ay, galpha)
        M += 2 * sym(Ay, E)
        M += 2 * sym(galpha, F)
        # hub rotor of joint i
        M += d["Jh"] * (galpha.T * galpha)
        # tip velocity in F_i: B = A + alpha' S (L, wL) + (0, wL')
        wL = sum(c * qk for c, qk in zip(d["pL"], Qi))
        B = A + S * sp.Matrix([d["L"], wL]) * galpha + ey * row(d["pL"], d["idx"])
        M += d["mt"] * (B.T * B)
        gtip = galpha + row(d["dL"], d["idx"])
        M += d["Jt"] * (gtip.T * gtip)
        # gravity potential (base frame y)
        R = _rot(alpha)
        tip = origin + R * sp.Matrix([d["L"], wL])
        if gravity:
            yb = d["m"] * origin[1] + R[1, 0] * d["s1"] + R[1, 1] * W0
            V += g * (yb + d["mt"] * tip[1])
        tips.append((tip[0], tip[1]))
        origin = tip

    M = M.applyfunc(lambda e: e)  # keep unexpanded; cse does the sharing
    qdv = sp.Matrix(qd)
    Mqd = M * qdv
    Tq = (qdv.T * Mqd)[0, 0]
    h = Mqd.jacobian(qv) * qdv - sp.Matrix([sp.diff(Tq, qk) for qk in q]) / 2
    if gravity:
        h += sp.Matrix([sp.diff(V, qk) for qk in q])
    return SymbolicArm(
        n=n, modes=modes, gravity=gravity, q=q, qd=qd, p=tuple(syms),
        param_names=tuple(names), M=M, h=h, V_gravity=V, tips=tuple(tips),
    )


def parameter_vector(arm, mode_shapes):
    """The parameter vector of :func:`derive`'s layout (``param_names``) for an arm and its modes.

    Actuators are not part of this model (the oracle has hub inertias only).
    """
    import numpy as np

    vals: list[float] = []
    for link, ms in zip(arm.links, mode_shapes):
        L, rho = link.length, link.rho
        vals += [L, rho * L, rho * L**2 / 2, rho * L**3 / 3, link.m_tip, link.J_tip, link.J_hub]
        vals += list(ms.int_phi) + list(ms.int_x_phi) + list(ms.tip) + list(ms.tip_slope)
        m = ms.n_modes
        vals += [ms.mass[j, k] for j in range(m) for k in range(j, m)]
    vals.append(arm.gravity)
    return np.asarray(vals, dtype=float)
