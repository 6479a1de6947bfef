"""The arm's equations of motion by link-by-link recursion (paper Sec. 2, Eq. 2-5): the ONE definition.

Everything else evaluates these functions: numba compiles them once for every
arm structure (the structure is data in the parameter vector, see
:mod:`flexopt.model.layout`), and :mod:`flexopt.model.tape` runs the very same
Python on tracing values to get straight-line expressions for Pyomo.  They
are written over a small algebra so that both work: ``+ - * /``, ``sin``,
``cos`` and the array constructors ``zeros``/``empty`` (module globals that
the tracer swaps for its own).

Kinematics (De Luca & Siciliano 1991, small deflections; the same model as
the symbolic oracle :mod:`flexopt.model.symbolic`).  Link ``i`` is a beam
along the x-axis of its frame ``F_i``; the point at abscissa ``x`` sits at
``r(x) = (x, w_i(x))``, ``w_i = phi_i(x) Q_i`` (Eq. 1).  ``F_{i+1}`` has its
origin at the deflected tip and is rotated by ``theta_{i+1} + w_i'(L_i)``.

Recursion, in the frame of each link (``S`` = rotation by +90 deg):

* origin velocity ``v_i = A_i q'`` (``A_i``: 2 x N), angular velocity
  ``omega_i = g_i q'`` (``g_i``: constant 1 x N);
* bias acceleration of the origin ``a_i`` (the acceleration at ``q'' = 0``),
  with gravity entering as an upward acceleration of the base;
* tip point: ``v_P = A_i q' + omega S r_L + (0, w_L')``,
  ``a_P = a_i - omega^2 r_L + 2 omega S (0, w_L')``; then
  ``A_{i+1} = R(rel)^T B_i``, ``a_{i+1} = R(rel)^T a_P``.

Body inertia: the kinetic energy of link ``i`` (beam, hub rotor spinning with
``omega_i``, tip mass at ``P``, tip rotary inertia spinning with
``omega_i + w_i'(L)``) is ``1/2 xi^T M_i(Q_i) xi`` in the link twist
``xi = (v_x, v_y, omega, Q_i')``, with blocks built from the modal integrals
(``e = int rho phi``, ``f = int rho x phi``, ``Mb = int rho phi phi^T``, tip
values).  ``M = sum_i J_i^T M_i J_i + diag(J_r)`` (``J_r``: rotor inertia
reflected through the gear, on the joint coordinate) and, d'Alembert,
``h = sum_bodies int J^T a_bias dm`` (Coriolis, centrifugal, gravity), which
equals ``Mdot q' - 1/2 d(q'^T M q')/dq + dV/dq`` because every body's kinetic
energy is that of its particles and the angular-velocity Jacobians are
constant.  Cost: O(n N^2) for M, O(n N) for h.
"""

from __future__ import annotations

from math import cos, sin


from .layout import (LINK_J_HUB, LINK_J_ROTOR, LINK_J_TIP, LINK_L, LINK_M, LINK_M_TIP, LINK_S1, LINK_S2,
                     LINK_SCALARS)

__all__ = ["arm_terms", "forward_kinematics"]


def arm_terms(q, qd, p, do_mass, do_bias, M, h, work):
    """Eq. (2): ``M = M(q)`` and ``h = h(q, q')`` by the link-by-link recursion.

    ``q``, ``qd``: generalized coordinates and velocities (N,); ``p``: the
    parameter vector of :mod:`flexopt.model.layout`; ``work``: scratch (6, N).
    ``do_mass``: fill ``M``; ``do_bias``: fill ``h`` (Coriolis, centrifugal and
    gravity; no stiffness, damping or friction).
    """
    n = int(p[0])
    grav = p[1]
    N = q.shape[0]
    if do_mass:
        for a in range(N):
            for b in range(a, N):
                M[a, b] = 0.0
    if do_bias:
        for a in range(N):
            h[a] = 0.0
    for a in range(N):
        for r in range(6):
            work[r, a] = 0.0
    Ax = work[0]           # origin velocity of F_i, in F_i: v = (Ax q', Ay q')
    Ay = work[1]
    gw = work[2]           # omega_i = gw q'
    Gx = work[3]           # (M_i J_i) rows, column by column
    Gy = work[4]
    Gw = work[5]
    gw[0] = 1.0
    ax = 0.0               # bias acceleration of the origin of F_i, in F_i
    ay = 0.0
    if grav != 0.0:        # gravity: an upward acceleration of the base
        ax = grav * sin(q[0])
        ay = grav * cos(q[0])
    om = qd[0]
    qo = n
    for i in range(n):
        m = int(p[2 + i])
        o = int(p[2 + n + i])
        L = p[o + LINK_L]
        mb = p[o + LINK_M]
        s1 = p[o + LINK_S1]
        mt = p[o + LINK_M_TIP]
        Jt = p[o + LINK_J_TIP]
        e0 = o + LINK_SCALARS
        f0 = e0 + m
        pl0 = f0 + m
        dl0 = pl0 + m
        mb0 = dl0 + m
        nc = i + 1 + qo - n  # active columns of (Ax, Ay, gw): joints 0..i, modes of links 0..i-1
        # elastic state of the link
        W0 = 0.0
        wL = 0.0
        dwL = 0.0
        eQd = 0.0
        dLQ = 0.0
        dLQd = 0.0
        for j in range(m):
            Qj = q[qo + j]
            Qdj = qd[qo + j]
            W0 = W0 + p[e0 + j] * Qj
            wL = wL + p[pl0 + j] * Qj
            dwL = dwL + p[pl0 + j] * Qdj
            eQd = eQd + p[e0 + j] * Qdj
            dLQ = dLQ + p[dl0 + j] * Qj
            dLQd = dLQd + p[dl0 + j] * Qdj
        # body inertia in xi = (v_x, v_y, omega, Q_i'): rigid block (M_xy = 0), then the rest
        mtot = mb + mt
        Mxw = -(W0 + mt * wL)
        Myw = s1 + mt * L
        if do_mass:
            WW = 0.0
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc = acc + p[mb0 + j * m + k] * q[qo + k]
                WW = WW + q[qo + j] * acc
            Mww = WW + p[o + LINK_S2] + p[o + LINK_J_HUB] + Jt + mt * (wL * wL + L * L)
            for a in range(nc):
                c = a if a <= i else a + n - i - 1
                Gx[c] = mtot * Ax[c] + Mxw * gw[c]
                Gy[c] = mtot * Ay[c] + Myw * gw[c]
                Gw[c] = Mxw * Ax[c] + Myw * Ay[c] + Mww * gw[c]
            for a in range(nc):  # J^T M_i J on the active columns (upper triangle: ca < cb)
                ca = a if a <= i else a + n - i - 1
                for b in range(a, nc):
                    cb = b if b <= i else b + n - i - 1
                    M[ca, cb] = M[ca, cb] + Ax[ca] * Gx[cb] + Ay[ca] * Gy[cb] + gw[ca] * Gw[cb]
            for j in range(m):
                Myj = p[e0 + j] + mt * p[pl0 + j]
                Mwj = p[f0 + j] + mt * L * p[pl0 + j] + Jt * p[dl0 + j]
                cj = qo + j
                for a in range(nc):
                    ca = a if a <= i else a + n - i - 1
                    M[ca, cj] = M[ca, cj] + Ay[ca] * Myj + gw[ca] * Mwj
                for k in range(j, m):
                    M[cj, qo + k] = M[cj, qo + k] + (p[mb0 + j * m + k] + mt * p[pl0 + j] * p[pl0 + k]
                                                     + Jt * p[dl0 + j] * p[dl0 + k])
            M[i, i] = M[i, i] + p[o + LINK_J_ROTOR]
        # bias accelerations: beam and tip mass (rotary inertias have none: constant Jacobians)
        om2 = om * om
        aPx = ax - om2 * L - 2.0 * om * dwL
        aPy = ay - om2 * wL
        if do_bias:
            QMbQd = 0.0
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc = acc + p[mb0 + j * m + k] * qd[qo + k]
                QMbQd = QMbQd + q[qo + j] * acc
            Fx = mb * ax - om2 * s1 - 2.0 * om * eQd + mt * aPx
            Fy = mb * ay - om2 * W0 + mt * aPy
            Fw = -W0 * ax + 2.0 * om * QMbQd + s1 * ay + mt * (L * aPy - wL * aPx)
            for a in range(nc):
                ca = a if a <= i else a + n - i - 1
                h[ca] = h[ca] + Ax[ca] * Fx + Ay[ca] * Fy + gw[ca] * Fw
            for j in range(m):
                MbQ = 0.0
                for k in range(m):
                    MbQ = MbQ + p[mb0 + j * m + k] * q[qo + k]
                h[qo + j] = h[qo + j] + p[e0 + j] * ay - om2 * MbQ + mt * p[pl0 + j] * aPy
        if i == n - 1:
            break
        # to the next frame, rotated by rel = theta_{i+1} + w_i'(L): A_{i+1} = R^T (A + S r_L g + e_y pL P)
        rel = q[i + 1] + dLQ
        cr = cos(rel)
        sr = sin(rel)
        for a in range(nc):
            ca = a if a <= i else a + n - i - 1
            bx = Ax[ca] - wL * gw[ca]
            by = Ay[ca] + L * gw[ca]
            Ax[ca] = cr * bx + sr * by
            Ay[ca] = cr * by - sr * bx
        for j in range(m):
            cj = qo + j
            Ax[cj] = sr * p[pl0 + j]
            Ay[cj] = cr * p[pl0 + j]
            gw[cj] = p[dl0 + j]
        gw[i + 1] = 1.0
        bx = cr * aPx + sr * aPy
        ay = cr * aPy - sr * aPx
        ax = bx
        om = om + dLQd + qd[i + 1]
        qo += m
    if do_mass:
        for a in range(N):
            for b in range(a + 1, N):
                M[b, a] = M[a, b]
    return 0


def forward_kinematics(q, p, tips):
    """Tip positions ``tips[i, :]`` (base frame, m) and the gravity potential energy (returned, J)."""
    n = int(p[0])
    grav = p[1]
    alpha = q[0]
    x0 = 0.0
    y0 = 0.0
    V = 0.0
    qo = n
    for i in range(n):
        m = int(p[2 + i])
        o = int(p[2 + n + i])
        L = p[o + LINK_L]
        e0 = o + LINK_SCALARS
        pl0 = e0 + 2 * m
        dl0 = pl0 + m
        W0 = 0.0
        wL = 0.0
        dLQ = 0.0
        for j in range(m):
            W0 = W0 + p[e0 + j] * q[qo + j]
            wL = wL + p[pl0 + j] * q[qo + j]
            dLQ = dLQ + p[dl0 + j] * q[qo + j]
        ca = cos(alpha)
        sa = sin(alpha)
        xt = x0 + ca * L - sa * wL
        yt = y0 + sa * L + ca * wL
        V = V + grav * (p[o + LINK_M] * y0 + sa * p[o + LINK_S1] + ca * W0 + p[o + LINK_M_TIP] * yt)
        tips[i, 0] = xt
        tips[i, 1] = yt
        x0 = xt
        y0 = yt
        if i < n - 1:
            alpha = alpha + q[i + 1] + dLQ
        qo += m
    return V
