"""Compiled kernels of the simulation layer: the zero-order-hold sample loop of Eq. (13) (a kernel module).

Written once against the model's kernels, compiled once and cached on disk;
for an arm with straight-line terms :meth:`ArmModel.specialised` gives its copy
for that structure (:mod:`flexopt.numerics.specialise`).  Nothing closes over a
structure: ``n`` and ``N`` come from the arrays.

:func:`zoh_block` is the sample loop, on B plants of one structure in lockstep
(the per-sample step has this one definition); :func:`zoh_loop` is it on one
plant, and :func:`zoh_batch` runs it on groups of plants in parallel (numba
``prange``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..model.kernels import held_rhs_of  # specialise
from ..numerics.jitcache import njit, static
from ..numerics.ode import dop853_hold_many, hold_many_workspace

__all__ = ["measure_angle", "filtered_difference", "affine_row", "zoh_block", "zoh_loop", "zoh_batch",
           "LOCKSTEP_PLANTS"]

_HELD_RHS_OF = static(held_rhs_of)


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


#: plants advanced in lockstep by one thread (:func:`zoh_block`): enough independent evaluations to fill the
#: processor's pipeline, few enough that a block of :func:`zoh_batch` still splits over the cores
LOCKSTEP_PLANTS = 8


@njit
def zoh_block(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
              p, K, D, rtol, atol, max_norm, delay, G, sd, snoise, sbias, LA, LB, LC, LD, LZ0, seg):
    """The sample loop on B plants of one structure, in lockstep (the one definition of a sample's step).

    Per sample k and plant b: measure (angles with noise and encoder rounding; velocity exact or the filtered
    difference, plus velocity noise; the strain-gauge signals s = G q + noise + bias), form the feedback of
    Eq. (13) plus the linear part on the errors e_k = (theta_d - theta_m, s_d - s_m) (u_lin = LC z + LD e,
    z' = LA z + LB e, z_0 = LZ0 e_0; the matrices of law ``seg[k]`` of the stacks), apply it ``delay``
    samples later on top of the feedforward u_ff,k (known ahead, so never late), saturate; then hold every
    plant's input over [t_k, t_{k+1}] (DOP853 on the plants in lockstep,
    :func:`~flexopt.numerics.ode.dop853_hold_many`: each plant's steps and bits are its own
    :func:`~flexopt.numerics.ode.dop853_hold`'s; no allocation inside the loop).

    Shared by the plants: the plan's samples (thd, dthd, uff, Kp, Kd: (ns, n)), the options and the linear law
    (delay, LA, LB, LC, LD, LZ0, seg).  Per plant b (leading axis): ``y0[b]`` (2N,), the joint noise ``nth[b]``,
    ``ndth[b]`` (ns, n), the parameters ``p[b]``, ``K[b]``, ``D[b]`` (N, N) and its gauges ``G[b]`` (n_s, N),
    ``sd[b]``, ``snoise[b]`` (ns, n_s), ``sbias[b]`` (n_s,).  Returns (status (B,), k_last (B,), Y (B, ns, 2N),
    U, TM, VM (B, ns, n), SM (B, ns, n_s), n_rhs, n_steps, n_saturated (B,)); a plant stopped at k_last (blow-up
    or integrator failure) keeps zero rows after it while the others go on.
    """
    B = y0.shape[0]
    ns, n = thd.shape
    N = y0.shape[1] // 2
    n_s = G.shape[1]
    nz = LA.shape[1]
    ny = n + n_s
    Y = np.zeros((B, ns, 2 * N))
    U = np.zeros((B, ns, n))
    TM = np.zeros((B, ns, n))
    VM = np.zeros((B, ns, n))
    SM = np.zeros((B, ns, n_s))
    u = np.zeros((B, n))
    prev = np.zeros((B, n))
    vf = np.zeros((B, n))
    z = np.zeros((B, nz))
    ring = np.zeros((B, max(delay, 1), n))  # feedback computed, not yet applied (zero before t0)
    e = np.zeros(ny)
    z_new = np.zeros(nz)
    fb = np.zeros(n)
    bundle = (u, p, K, D, np.empty(N), np.empty(N), np.empty((N, N)), np.empty((8, N)))  # + held_workspace(N)
    work = hold_many_workspace(B, 2 * N)
    y = y0.copy()
    H = np.zeros(B)
    live = np.ones(B, np.bool_)
    status = np.zeros(B, np.int64)
    k_last = np.full(B, ns - 1, np.int64)
    n_rhs = np.zeros(B, np.int64)
    n_steps = np.zeros(B, np.int64)
    n_sat = np.zeros(B, np.int64)
    st = np.zeros(B, np.int64)
    nr = np.zeros(B, np.int64)
    nst = np.zeros(B, np.int64)
    for k in range(ns):
        alive = 0
        for b in range(B):
            if not live[b]:
                continue
            alive += 1
            yb = y[b]
            for i in range(2 * N):
                Y[b, k, i] = yb[i]
            for j in range(n):
                th_m = measure_angle(yb[j], nth[b, k, j], qstep[j])
                if difference:
                    if k == 0:
                        prev[b, j] = th_m  # the controller starts at rest
                    vf[b, j] = filtered_difference(th_m, prev[b, j], vf[b, j], alpha, Ts)
                    prev[b, j] = th_m
                    v_m = vf[b, j] + ndth[b, k, j]
                else:
                    v_m = yb[N + j] + ndth[b, k, j]
                TM[b, k, j] = th_m
                VM[b, k, j] = v_m
                e[j] = thd[k, j] - th_m
                fb[j] = Kp[k, j] * e[j] + Kd[k, j] * (dthd[k, j] - v_m)
            for i in range(n_s):
                s_m = sbias[b, i] + snoise[b, k, i]
                for c in range(N):
                    s_m += G[b, i, c] * yb[c]
                SM[b, k, i] = s_m
                e[n + i] = sd[b, k, i] - s_m
            g = seg[k]
            zb = z[b]
            if k == 0:  # the law's initial state from the first errors (no states: nothing)
                for r in range(nz):
                    zb[r] = affine_row(LZ0, e, LZ0, e[:0], r)
            for j in range(n):
                fb[j] += affine_row(LC[g], zb, LD[g], e, j)
            for r in range(nz):
                z_new[r] = affine_row(LA[g], zb, LB[g], e, r)
            for r in range(nz):
                zb[r] = z_new[r]
            slot = k % delay if delay > 0 else 0
            for j in range(n):
                if delay > 0:
                    late = ring[b, slot, j]
                    ring[b, slot, j] = fb[j]
                else:
                    late = fb[j]
                v = uff[k, j] + late
                if abs(v) > ulim[j]:
                    v = ulim[j] if v > 0 else -ulim[j]
                    n_sat[b] += 1
                u[b, j] = v
                U[b, k, j] = v
        if k == ns - 1 or alive == 0:
            break
        dop853_hold_many(_HELD_RHS_OF, bundle, t0 + k * Ts, t0 + (k + 1) * Ts, y, rtol, atol, H, work,
                         live, st, nr, nst)
        for b in range(B):
            if not live[b]:
                continue
            n_rhs[b] += nr[b]
            n_steps[b] += nst[b]
            if st[b] != 0:
                status[b] = 10 + st[b]
                k_last[b] = k
                live[b] = False
                continue
            big = 0.0
            for i in range(2 * N):
                a = abs(y[b, i])
                if not (a <= big):  # NaN-safe max
                    big = a
            if not (big <= max_norm):
                status[b] = 2
                k_last[b] = k
                live[b] = False
    return status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_sat


@njit
def zoh_loop(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
             p, K, D, rtol, atol, max_norm, delay, G, sd, snoise, sbias, LA, LB, LC, LD, LZ0, seg):
    """:func:`zoh_block` on one plant (its arguments without the leading plant axis).

    Returns (status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_saturated)."""
    st, kl, Y, U, TM, VM, SM, nr, nst, nsat = zoh_block(
        t0, Ts, _one(y0), thd, dthd, uff, Kp, Kd, _one(nth), _one(ndth), ulim, qstep, difference, alpha,
        _one(p), _one(K), _one(D), rtol, atol, max_norm, delay, _one(G), _one(sd), _one(snoise), _one(sbias),
        LA, LB, LC, LD, LZ0, seg)
    return st[0], kl[0], Y[0], U[0], TM[0], VM[0], SM[0], nr[0], nst[0], nsat[0]


@njit(inline="always")
def _one(a):
    """``a`` with a leading axis of one plant (a view of a contiguous copy)."""
    c = np.ascontiguousarray(a)
    return c.reshape((1,) + c.shape)


@njit(parallel=True, nogil=True)
def zoh_batch(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
              p, K, D, rtol, atol, max_norm, delay, G, sd, snoise, sbias, LA, LB, LC, LD, LZ0, seg):
    """:func:`zoh_block` on B plants, in groups of :data:`LOCKSTEP_PLANTS` plants run in parallel (``prange``).

    The arguments and results of :func:`zoh_block`; each plant's samples are those of its own
    :func:`zoh_loop` call (bit for bit: a plant's arithmetic does not depend on its neighbours).  Releases the
    GIL: a Python thread can prepare the next block meanwhile (:meth:`ClosedLoop.summaries`).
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
    groups = (B + LOCKSTEP_PLANTS - 1) // LOCKSTEP_PLANTS
    for g in prange(groups):
        lo = g * B // groups
        hi = (g + 1) * B // groups
        st, kl, Yg, Ug, TMg, VMg, SMg, nr, nst, nsat = zoh_block(
            t0, Ts, y0[lo:hi], thd, dthd, uff, Kp, Kd, nth[lo:hi], ndth[lo:hi], ulim, qstep, difference, alpha,
            p[lo:hi], K[lo:hi], D[lo:hi], rtol, atol, max_norm, delay, G[lo:hi], sd[lo:hi], snoise[lo:hi],
            sbias[lo:hi], LA, LB, LC, LD, LZ0, seg)
        for b in range(hi - lo):
            status[lo + b] = st[b]
            k_last[lo + b] = kl[b]
            n_rhs[lo + b] = nr[b]
            n_steps[lo + b] = nst[b]
            n_sat[lo + b] = nsat[b]
            for k in range(kl[b] + 1):
                for i in range(N2):
                    Y[lo + b, k, i] = Yg[b, k, i]
                for j in range(n):
                    U[lo + b, k, j] = Ug[b, k, j]
                    TM[lo + b, k, j] = TMg[b, k, j]
                    VM[lo + b, k, j] = VMg[b, k, j]
                for i in range(n_s):
                    SM[lo + b, k, i] = SMg[b, k, i]
    return status, k_last, Y, U, TM, VM, SM, n_rhs, n_steps, n_sat
