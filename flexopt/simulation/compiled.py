"""Compiled kernels of the simulation layer: the zero-order-hold sample loop of Eq. (13) (a kernel module).

Written once against the model's kernels, compiled once and cached on disk;
for an arm with straight-line terms :meth:`ArmModel.specialised` gives its copy
for that structure (:mod:`flexopt.numerics.specialise`).  Nothing closes over a
structure: ``n`` and ``N`` come from the arrays.

:func:`zoh_batch` runs :func:`zoh_loop` on a block of plants of one
structure in one call, in parallel over the plants (numba ``prange``): the
per-sample step has one definition, :func:`zoh_loop`'s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..model.kernels import held_rhs  # specialise
from ..numerics.jitcache import njit, static
from ..numerics.ode import dop853_hold

__all__ = ["measure_angle", "filtered_difference", "affine_row", "zoh_loop", "zoh_batch"]

_HELD_RHS = static(held_rhs)


@njit
def measure_angle(theta, noise, step):
    """Encoder reading: theta + noise, rounded to a multiple of ``step`` (rad) when step > 0."""
    v = theta + noise
    if step > 0.0:
        v = step * math.floor(v / step + 0.5)
    return v


@njit
def filtered_difference(theta_meas, theta_prev, v_prev, alpha, Ts):
    """One step of the testbed estimate: v_k = alpha v_{k-1} + (1 - alpha) (theta_k - theta_{k-1}) / Ts."""
    return alpha * v_prev + (1.0 - alpha) * (theta_meas - theta_prev) / Ts


@njit(inline="always")
def affine_row(P, x, Q, w, i):
    """Row i of P x + Q w (a linear law's output or next state), summed in that order."""
    acc = 0.0
    for c in range(x.shape[0]):
        acc += P[i, c] * x[c]
    for c in range(w.shape[0]):
        acc += Q[i, c] * w[c]
    return acc


@njit
def zoh_loop(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
             p, K, D, rtol, atol, max_norm, delay, G, sd, snoise, sbias, LA, LB, LC, LD, LZ0, seg):
    """The sample loop: per sample k measure (angles with noise and encoder rounding; velocity exact or the
    filtered difference, plus velocity noise; the strain-gauge signals s = G q + noise + bias), form the
    feedback of Eq. (13) plus the linear part on the errors e_k = (theta_d - theta_m, s_d - s_m)
    (u_lin = LC z + LD e, z' = LA z + LB e, z_0 = LZ0 e_0; the matrices of law ``seg[k]`` of the stacks),
    apply it ``delay`` samples later on top of the
    feedforward u_ff,k (known ahead, so never late), saturate, hold it over [t_k, t_{k+1}] (DOP853 on the
    plant, :func:`~flexopt.numerics.ode.dop853_hold`: no allocation inside the loop).
    Returns (status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_saturated)."""
    ns, n = thd.shape
    N = y0.shape[0] // 2
    n_s = G.shape[0]
    nz = LA.shape[1]
    ny = n + n_s
    Y = np.empty((ns, 2 * N))
    U = np.empty((ns, n))
    TM = np.empty((ns, n))
    VM = np.empty((ns, n))
    SM = np.empty((ns, n_s))
    u = np.zeros(n)
    prev = np.zeros(n)
    vf = np.zeros(n)
    e = np.zeros(ny)
    z = np.zeros(nz)
    z_new = np.zeros(nz)
    fb = np.zeros(n)
    ring = np.zeros((max(delay, 1), n))  # feedback computed, not yet applied (zero before t0)
    args = (u, p, K, D, np.empty(N), np.empty(N), np.empty((N, N)), np.empty((8, N)))  # + held_workspace(N)
    work = (np.empty((12, 2 * N)), np.empty(2 * N), np.empty(2 * N))  # hold_workspace(2 N)
    y = y0.copy()
    h = 0.0
    status = 0
    k_last = ns - 1
    n_rhs = 0
    n_steps = 0
    n_sat = 0
    for k in range(ns):
        for i in range(2 * N):
            Y[k, i] = y[i]
        for j in range(n):
            th_m = measure_angle(y[j], nth[k, j], qstep[j])
            if difference:
                if k == 0:
                    prev[j] = th_m  # the controller starts at rest
                vf[j] = filtered_difference(th_m, prev[j], vf[j], alpha, Ts)
                prev[j] = th_m
                v_m = vf[j] + ndth[k, j]
            else:
                v_m = y[N + j] + ndth[k, j]
            TM[k, j] = th_m
            VM[k, j] = v_m
            e[j] = thd[k, j] - th_m
            fb[j] = Kp[k, j] * e[j] + Kd[k, j] * (dthd[k, j] - v_m)
        for i in range(n_s):
            s_m = sbias[i] + snoise[k, i]
            for c in range(N):
                s_m += G[i, c] * y[c]
            SM[k, i] = s_m
            e[n + i] = sd[k, i] - s_m
        g = seg[k]
        if k == 0:  # the law's initial state from the first errors (no states: nothing)
            for r in range(nz):
                z[r] = affine_row(LZ0, e, LZ0, e[:0], r)
        for j in range(n):
            fb[j] += affine_row(LC[g], z, LD[g], e, j)
        for r in range(nz):
            z_new[r] = affine_row(LA[g], z, LB[g], e, r)
        for r in range(nz):
            z[r] = z_new[r]
        slot = k % delay if delay > 0 else 0
        for j in range(n):
            if delay > 0:
                late = ring[slot, j]
                ring[slot, j] = fb[j]
            else:
                late = fb[j]
            v = uff[k, j] + late
            if abs(v) > ulim[j]:
                v = ulim[j] if v > 0 else -ulim[j]
                n_sat += 1
            u[j] = v
            U[k, j] = v
        if k == ns - 1:
            break
        st, h, nr, nst = dop853_hold(_HELD_RHS, t0 + k * Ts, t0 + (k + 1) * Ts, y, args, rtol, atol, h, work)
        n_rhs += nr
        n_steps += nst
        if st != 0:
            status = 10 + st
            k_last = k
            break
        big = 0.0
        for i in range(2 * N):
            a = abs(y[i])
            if not (a <= big):  # NaN-safe max
                big = a
        if not (big <= max_norm):
            status = 2
            k_last = k
            break
    return status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_sat


@njit(parallel=True)
def zoh_batch(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
              p, K, D, rtol, atol, max_norm, delay, G, sd, snoise, sbias, LA, LB, LC, LD, LZ0, seg):
    """:func:`zoh_loop` on B plants of one structure, in parallel over the plants (``prange``).

    Shared by the plants: the plan's samples (thd, dthd, uff, Kp, Kd: (ns, n)), the options and the linear law
    (delay, LA, LB, LC, LD, LZ0, seg).  Per plant b (leading axis): ``y0[b]`` (2N,), the joint noise ``nth[b]``,
    ``ndth[b]`` (ns, n), the parameters ``p[b]``, ``K[b]``, ``D[b]`` (N, N) and its gauges ``G[b]`` (n_s, N),
    ``sd[b]``, ``snoise[b]`` (ns, n_s), ``sbias[b]`` (n_s,).  Each plant runs :func:`zoh_loop` itself (the
    arithmetic of one call per plant).  Returns (status (B,), k_last (B,), Y (B, ns, 2N), U, TM, VM
    (B, ns, n), SM (B, ns, n_s), n_rhs, n_steps, n_saturated (B,)); rows after a plant's k_last are zero.
    """
    B = y0.shape[0]
    ns, n = thd.shape
    N2 = y0.shape[1]
    n_s = G.shape[1]
    status = np.zeros(B, np.int64)
    k_last = np.zeros(B, np.int64)
    n_rhs = np.zeros(B, np.int64)
    n_steps = np.zeros(B, np.int64)
    n_sat = np.zeros(B, np.int64)
    Y = np.zeros((B, ns, N2))
    U = np.zeros((B, ns, n))
    TM = np.zeros((B, ns, n))
    VM = np.zeros((B, ns, n))
    SM = np.zeros((B, ns, n_s))
    for b in prange(B):
        st, kl, Yb, Ub, TMb, VMb, SMb, nr, nst, nsat = zoh_loop(
            t0, Ts, y0[b], thd, dthd, uff, Kp, Kd, nth[b], ndth[b], ulim, qstep, difference, alpha,
            p[b], K[b], D[b], rtol, atol, max_norm, delay, G[b], sd[b], snoise[b], sbias[b], LA, LB, LC, LD, LZ0,
            seg)
        status[b] = st
        k_last[b] = kl
        n_rhs[b] = nr
        n_steps[b] = nst
        n_sat[b] = nsat
        for k in range(kl + 1):
            for i in range(N2):
                Y[b, k, i] = Yb[k, i]
            for j in range(n):
                U[b, k, j] = Ub[k, j]
                TM[b, k, j] = TMb[k, j]
                VM[b, k, j] = VMb[k, j]
            for i in range(n_s):
                SM[b, k, i] = SMb[k, i]
    return status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_sat
