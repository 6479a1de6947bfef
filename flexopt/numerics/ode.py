"""Compiled explicit adaptive Runge–Kutta integrator (DOP853) with dense output.

Everything here runs in numba nopython mode; the right-hand side is a numba-jitted
function passed as an argument (no Python callbacks)::

    @njit
    def rhs(t, y, args, out):      # writes dy/dt into out (float64 1-D)
        ...

Method: Dormand–Prince 8(5,3) ("DOP853", Hairer, Nørsett & Wanner, *Solving ODEs I*,
Sec. II.10) with the 7th-order continuous extension (3 extra RHS evaluations per
accepted step).  Error norm, step-size controller and initial-step heuristic follow
``scipy.integrate.solve_ivp(method="DOP853")`` exactly (same number of steps and RHS
evaluations), so results are directly comparable with scipy.

Time may run backward (``t1 < t0``).

Layers: numerics is the bottom layer; no physics here.

Compiled API (call from other jitted code):

* ``dop853_solve(rhs, t0, t1, y0, args, rtol, atol, max_steps, max_norm, first_step)
  -> (status, t_nodes, y_nodes, dense_coeffs, n_steps, n_rhs, n_rejected)``
* ``dense_eval(t_nodes, dense_coeffs, t, out)`` / ``dense_eval_many(t_nodes, dense_coeffs, ts, out)``
* ``dop853_advance(rhs, t, t_end, y, args, rtol, atol, h_guess)
  -> (status, y_new, h_next, n_rhs, n_steps)``
* ``dop853_hold(rhs, t, t_end, y, args, rtol, atol, h_guess, work)
  -> (status, h_next, n_rhs, n_steps)``: the same steps as ``dop853_advance``,
  in place in ``y``, on a preallocated workspace (:func:`hold_workspace`), without
  the first-same-as-last evaluation at ``t_end`` that a held (zero-order-hold)
  input makes useless: 12 RHS evaluations per single-step interval instead of 13.
* ``dop853_hold_many(rhs_of, bundle, t, t_end, Y, rtol, atol, H, work, live, status, n_rhs, n_steps)``:
  ``dop853_hold`` on B states at once, in lockstep (one stage of every state, then the
  next stage): each state's arithmetic is ``dop853_hold``'s, bit for bit, and the
  independent evaluations overlap in the processor instead of waiting on each other.

Status codes: 0 success, 1 max_steps exceeded, 2 blow-up (``max|y| > max_norm``),
3 step-size underflow or non-finite values.

Python API: ``integrate(...) -> OdeSolution``.

Caching: the functions that take ``rhs`` as an argument are not cached themselves
(numba keys a function that receives another by that function's identity, which
no later process shares).  Callers that want a cached integration define a
module-level cached kernel that calls ``dop853_solve(their_rhs, ...)`` with
``their_rhs`` a global: the specialisation is compiled into, and cached with,
that kernel (e.g. :func:`flexopt.control.compiled.backward_solve`).  The
arithmetic helpers that do not take ``rhs`` are cached.

The DOP853 coefficients below are copied from SciPy
(``scipy/integrate/_ivp/dop853_coefficients.py``, BSD-3-Clause), which in turn takes
them from Hairer's Fortran code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit as _numba_njit

from .jitcache import njit

__all__ = [
    "STATUS_SUCCESS",
    "STATUS_MAX_STEPS",
    "STATUS_BLOW_UP",
    "STATUS_STEP_UNDERFLOW",
    "STATUS_NAMES",
    "OdeStats",
    "OdeSolution",
    "integrate",
    "dop853_solve",
    "dop853_advance",
    "dop853_hold",
    "hold_workspace",
    "dop853_hold_many",
    "hold_many_workspace",
    "dense_eval",
    "dense_eval_many",
]

STATUS_SUCCESS = 0
STATUS_MAX_STEPS = 1
STATUS_BLOW_UP = 2
STATUS_STEP_UNDERFLOW = 3
STATUS_NAMES = ("success", "max_steps", "blow_up", "step_underflow")

# ---------------------------------------------------------------------------
# DOP853 coefficients (copied from SciPy's dop853_coefficients.py)
# ---------------------------------------------------------------------------
_N_STAGES = 12
_N_STAGES_EXTENDED = 16
_INTERPOLATOR_POWER = 7

_C = np.array([0.0,
              0.526001519587677318785587544488e-01,
              0.789002279381515978178381316732e-01,
              0.118350341907227396726757197510,
              0.281649658092772603273242802490,
              0.333333333333333333333333333333,
              0.25,
              0.307692307692307692307692307692,
              0.651282051282051282051282051282,
              0.6,
              0.857142857142857142857142857142,
              1.0,
              1.0,
              0.1,
              0.2,
              0.777777777777777777777777777778])

_A = np.zeros((_N_STAGES_EXTENDED, _N_STAGES_EXTENDED))
_A[1, 0] = 5.26001519587677318785587544488e-2

_A[2, 0] = 1.97250569845378994544595329183e-2
_A[2, 1] = 5.91751709536136983633785987549e-2

_A[3, 0] = 2.95875854768068491816892993775e-2
_A[3, 2] = 8.87627564304205475450678981324e-2

_A[4, 0] = 2.41365134159266685502369798665e-1
_A[4, 2] = -8.84549479328286085344864962717e-1
_A[4, 3] = 9.24834003261792003115737966543e-1

_A[5, 0] = 3.7037037037037037037037037037e-2
_A[5, 3] = 1.70828608729473871279604482173e-1
_A[5, 4] = 1.25467687566822425016691814123e-1

_A[6, 0] = 3.7109375e-2
_A[6, 3] = 1.70252211019544039314978060272e-1
_A[6, 4] = 6.02165389804559606850219397283e-2
_A[6, 5] = -1.7578125e-2

_A[7, 0] = 3.70920001185047927108779319836e-2
_A[7, 3] = 1.70383925712239993810214054705e-1
_A[7, 4] = 1.07262030446373284651809199168e-1
_A[7, 5] = -1.53194377486244017527936158236e-2
_A[7, 6] = 8.27378916381402288758473766002e-3

_A[8, 0] = 6.24110958716075717114429577812e-1
_A[8, 3] = -3.36089262944694129406857109825
_A[8, 4] = -8.68219346841726006818189891453e-1
_A[8, 5] = 2.75920996994467083049415600797e1
_A[8, 6] = 2.01540675504778934086186788979e1
_A[8, 7] = -4.34898841810699588477366255144e1

_A[9, 0] = 4.77662536438264365890433908527e-1
_A[9, 3] = -2.48811461997166764192642586468
_A[9, 4] = -5.90290826836842996371446475743e-1
_A[9, 5] = 2.12300514481811942347288949897e1
_A[9, 6] = 1.52792336328824235832596922938e1
_A[9, 7] = -3.32882109689848629194453265587e1
_A[9, 8] = -2.03312017085086261358222928593e-2

_A[10, 0] = -9.3714243008598732571704021658e-1
_A[10, 3] = 5.18637242884406370830023853209
_A[10, 4] = 1.09143734899672957818500254654
_A[10, 5] = -8.14978701074692612513997267357
_A[10, 6] = -1.85200656599969598641566180701e1
_A[10, 7] = 2.27394870993505042818970056734e1
_A[10, 8] = 2.49360555267965238987089396762
_A[10, 9] = -3.0467644718982195003823669022

_A[11, 0] = 2.27331014751653820792359768449
_A[11, 3] = -1.05344954667372501984066689879e1
_A[11, 4] = -2.00087205822486249909675718444
_A[11, 5] = -1.79589318631187989172765950534e1
_A[11, 6] = 2.79488845294199600508499808837e1
_A[11, 7] = -2.85899827713502369474065508674
_A[11, 8] = -8.87285693353062954433549289258
_A[11, 9] = 1.23605671757943030647266201528e1
_A[11, 10] = 6.43392746015763530355970484046e-1

_A[12, 0] = 5.42937341165687622380535766363e-2
_A[12, 5] = 4.45031289275240888144113950566
_A[12, 6] = 1.89151789931450038304281599044
_A[12, 7] = -5.8012039600105847814672114227
_A[12, 8] = 3.1116436695781989440891606237e-1
_A[12, 9] = -1.52160949662516078556178806805e-1
_A[12, 10] = 2.01365400804030348374776537501e-1
_A[12, 11] = 4.47106157277725905176885569043e-2

_A[13, 0] = 5.61675022830479523392909219681e-2
_A[13, 6] = 2.53500210216624811088794765333e-1
_A[13, 7] = -2.46239037470802489917441475441e-1
_A[13, 8] = -1.24191423263816360469010140626e-1
_A[13, 9] = 1.5329179827876569731206322685e-1
_A[13, 10] = 8.20105229563468988491666602057e-3
_A[13, 11] = 7.56789766054569976138603589584e-3
_A[13, 12] = -8.298e-3

_A[14, 0] = 3.18346481635021405060768473261e-2
_A[14, 5] = 2.83009096723667755288322961402e-2
_A[14, 6] = 5.35419883074385676223797384372e-2
_A[14, 7] = -5.49237485713909884646569340306e-2
_A[14, 10] = -1.08347328697249322858509316994e-4
_A[14, 11] = 3.82571090835658412954920192323e-4
_A[14, 12] = -3.40465008687404560802977114492e-4
_A[14, 13] = 1.41312443674632500278074618366e-1

_A[15, 0] = -4.28896301583791923408573538692e-1
_A[15, 5] = -4.69762141536116384314449447206
_A[15, 6] = 7.68342119606259904184240953878
_A[15, 7] = 4.06898981839711007970213554331
_A[15, 8] = 3.56727187455281109270669543021e-1
_A[15, 12] = -1.39902416515901462129418009734e-3
_A[15, 13] = 2.9475147891527723389556272149
_A[15, 14] = -9.15095847217987001081870187138


_B = _A[_N_STAGES, :_N_STAGES]

_E3 = np.zeros(_N_STAGES + 1)
_E3[:-1] = _B.copy()
_E3[0] -= 0.244094488188976377952755905512
_E3[8] -= 0.733846688281611857341361741547
_E3[11] -= 0.220588235294117647058823529412e-1

_E5 = np.zeros(_N_STAGES + 1)
_E5[0] = 0.1312004499419488073250102996e-1
_E5[5] = -0.1225156446376204440720569753e+1
_E5[6] = -0.4957589496572501915214079952
_E5[7] = 0.1664377182454986536961530415e+1
_E5[8] = -0.3503288487499736816886487290
_E5[9] = 0.3341791187130174790297318841
_E5[10] = 0.8192320648511571246570742613e-1
_E5[11] = -0.2235530786388629525884427845e-1

# First 3 coefficients are computed separately.
_D = np.zeros((_INTERPOLATOR_POWER - 3, _N_STAGES_EXTENDED))
_D[0, 0] = -0.84289382761090128651353491142e+1
_D[0, 5] = 0.56671495351937776962531783590
_D[0, 6] = -0.30689499459498916912797304727e+1
_D[0, 7] = 0.23846676565120698287728149680e+1
_D[0, 8] = 0.21170345824450282767155149946e+1
_D[0, 9] = -0.87139158377797299206789907490
_D[0, 10] = 0.22404374302607882758541771650e+1
_D[0, 11] = 0.63157877876946881815570249290
_D[0, 12] = -0.88990336451333310820698117400e-1
_D[0, 13] = 0.18148505520854727256656404962e+2
_D[0, 14] = -0.91946323924783554000451984436e+1
_D[0, 15] = -0.44360363875948939664310572000e+1

_D[1, 0] = 0.10427508642579134603413151009e+2
_D[1, 5] = 0.24228349177525818288430175319e+3
_D[1, 6] = 0.16520045171727028198505394887e+3
_D[1, 7] = -0.37454675472269020279518312152e+3
_D[1, 8] = -0.22113666853125306036270938578e+2
_D[1, 9] = 0.77334326684722638389603898808e+1
_D[1, 10] = -0.30674084731089398182061213626e+2
_D[1, 11] = -0.93321305264302278729567221706e+1
_D[1, 12] = 0.15697238121770843886131091075e+2
_D[1, 13] = -0.31139403219565177677282850411e+2
_D[1, 14] = -0.93529243588444783865713862664e+1
_D[1, 15] = 0.35816841486394083752465898540e+2

_D[2, 0] = 0.19985053242002433820987653617e+2
_D[2, 5] = -0.38703730874935176555105901742e+3
_D[2, 6] = -0.18917813819516756882830838328e+3
_D[2, 7] = 0.52780815920542364900561016686e+3
_D[2, 8] = -0.11573902539959630126141871134e+2
_D[2, 9] = 0.68812326946963000169666922661e+1
_D[2, 10] = -0.10006050966910838403183860980e+1
_D[2, 11] = 0.77771377980534432092869265740
_D[2, 12] = -0.27782057523535084065932004339e+1
_D[2, 13] = -0.60196695231264120758267380846e+2
_D[2, 14] = 0.84320405506677161018159903784e+2
_D[2, 15] = 0.11992291136182789328035130030e+2

_D[3, 0] = -0.25693933462703749003312586129e+2
_D[3, 5] = -0.15418974869023643374053993627e+3
_D[3, 6] = -0.23152937917604549567536039109e+3
_D[3, 7] = 0.35763911791061412378285349910e+3
_D[3, 8] = 0.93405324183624310003907691704e+2
_D[3, 9] = -0.37458323136451633156875139351e+2
_D[3, 10] = 0.10409964950896230045147246184e+3
_D[3, 11] = 0.29840293426660503123344363579e+2
_D[3, 12] = -0.43533456590011143754432175058e+2
_D[3, 13] = 0.96324553959188282948394950600e+2
_D[3, 14] = -0.39177261675615439165231486172e+2
_D[3, 15] = -0.14972683625798562581422125276e+3

_B = _B.copy()
_N_DENSE = _INTERPOLATOR_POWER + 1  # rows per step in dense_coeffs: y_old, F[0..6]

# Controller constants (as scipy.integrate._ivp.rk)
_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_ERROR_EXPONENT = -1.0 / 8.0  # error estimator order 7


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit
def _rms_norm_scaled(x, scale):
    s = 0.0
    for i in range(x.shape[0]):
        v = x[i] / scale[i]
        s += v * v
    return np.sqrt(s / x.shape[0])


@njit
def _initial_step_probe(t0, y0, f0, t_bound, direction, rtol, atol, ytmp):
    """First half of scipy's select_initial_step: h0 (0 on an empty interval), and the probe state
    ytmp = y0 + h0 f0 at which the caller evaluates f."""
    n = y0.shape[0]
    interval = abs(t_bound - t0)
    if interval == 0.0:
        return 0.0
    d0 = 0.0
    d1 = 0.0
    for i in range(n):
        sc = atol + abs(y0[i]) * rtol
        d0 += (y0[i] / sc) ** 2
        d1 += (f0[i] / sc) ** 2
    d0 = np.sqrt(d0 / n)
    d1 = np.sqrt(d1 / n)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    h0 = min(h0, interval)
    for i in range(n):
        ytmp[i] = y0[i] + h0 * direction * f0[i]
    return h0


@njit
def _initial_step_from_probe(t0, y0, f0, ftmp, h0, t_bound, rtol, atol):
    """Second half of scipy's select_initial_step, from f at the probe state (``ftmp``)."""
    n = y0.shape[0]
    interval = abs(t_bound - t0)
    d1 = 0.0
    d2 = 0.0
    for i in range(n):
        sc = atol + abs(y0[i]) * rtol
        d1 += (f0[i] / sc) ** 2
        d2 += ((ftmp[i] - f0[i]) / sc) ** 2
    d1 = np.sqrt(d1 / n)
    d2 = np.sqrt(d2 / n) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    return min(100.0 * h0, h1, interval)


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def _select_initial_step(rhs, t0, y0, f0, args, t_bound, direction, rtol, atol, ytmp, ftmp):
    """Initial |h| as scipy's select_initial_step (1 RHS evaluation)."""
    h0 = _initial_step_probe(t0, y0, f0, t_bound, direction, rtol, atol, ytmp)
    if h0 == 0.0:
        return 0.0
    rhs(t0 + h0 * direction, ytmp, args, ftmp)
    return _initial_step_from_probe(t0, y0, f0, ftmp, h0, t_bound, rtol, atol)


@njit(inline="always")
def _weighted_stages(W, K, m, out):
    """out = sum_{j<m} W[j] K[j], summed over j in order for each component, the components innermost
    (contiguous: the compiler vectorises across them; each component's sum is the same as one by one)."""
    n = out.shape[0]
    for i in range(n):
        out[i] = 0.0
    for j in range(m):
        w = W[j]
        Kj = K[j]
        for i in range(n):
            out[i] += w * Kj[i]


@njit(inline="always")
def _stage_input(y, h, K, s, ytmp):
    """ytmp = y + h * sum_{j<s} A[s, j] K[j]  (rhs-independent, cached; the sum as :func:`_weighted_stages`)."""
    _weighted_stages(_A[s], K, s, ytmp)
    for i in range(y.shape[0]):
        ytmp[i] = y[i] + h * ytmp[i]


@njit(inline="always")
def _solution_update(y, h, K, y_new):
    """y_new = y + h * sum_j B[j] K[j] (the sum as :func:`_weighted_stages`)."""
    _weighted_stages(_B, K, _N_STAGES, y_new)
    for i in range(y.shape[0]):
        y_new[i] = y[i] + h * y_new[i]


@njit
def _error_norm(y, y_new, h, K, rtol, atol):
    """scipy DOP853._estimate_error_norm: err5 with err3 correction, RMS-scaled."""
    n = y.shape[0]
    e5s = 0.0
    e3s = 0.0
    for i in range(n):
        e5 = 0.0
        e3 = 0.0
        for j in range(_N_STAGES + 1):
            e5 += _E5[j] * K[j, i]
            e3 += _E3[j] * K[j, i]
        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
        e5 /= sc
        e3 /= sc
        e5s += e5 * e5
        e3s += e3 * e3
    if e5s == 0.0 and e3s == 0.0:
        return 0.0
    return abs(h) * e5s / np.sqrt((e5s + 0.01 * e3s) * n)


@njit
def _dense_from_stages(y, y_new, h, K, out):
    """out (8, n): row 0 = y_old, rows 1..7 = scipy's F[0..6] (needs K[0:16])."""
    n = y.shape[0]
    for i in range(n):
        dy = y_new[i] - y[i]
        out[0, i] = y[i]
        out[1, i] = dy
        out[2, i] = h * K[0, i] - dy
        out[3, i] = 2.0 * dy - h * (K[_N_STAGES, i] + K[0, i])
        for r in range(_INTERPOLATOR_POWER - 3):
            acc = 0.0
            for j in range(_N_STAGES_EXTENDED):
                acc += _D[r, j] * K[j, i]
            out[4 + r, i] = h * acc


# The functions below take ``rhs`` as an argument, so numba specialises them per RHS
# and (as of numba 0.68) cannot reuse them from the on-disk cache in a new process:
# keep them thin; the arithmetic lives in the cached rhs-independent kernels above.
@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def _rk_step(rhs, t, y, h, args, K, ytmp, y_new, rtol, atol):
    """One DOP853 attempt from (t, y) with step h; K[0] must hold f(t, y).

    Fills K[1:12] with the stages, y_new, K[12] = f(t+h, y_new) and returns the
    scipy error norm (12 RHS evaluations).
    """
    for s in range(1, _N_STAGES):
        _stage_input(y, h, K, s, ytmp)
        rhs(t + _C[s] * h, ytmp, args, K[s])
    _solution_update(y, h, K, y_new)
    rhs(t + h, y_new, args, K[_N_STAGES])
    return _error_norm(y, y_new, h, K, rtol, atol)


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def _dense_coeffs_step(rhs, t, y, y_new, h, args, K, ytmp, out):
    """7th-order continuous extension for the accepted step (3 RHS evaluations)."""
    for s in range(_N_STAGES + 1, _N_STAGES_EXTENDED):
        _stage_input(y, h, K, s, ytmp)
        rhs(t + _C[s] * h, ytmp, args, K[s])
    _dense_from_stages(y, y_new, h, K, out)


@njit(inline="always")
def _step_control(err, h_abs, h_prop, rejected, clipped):
    """The step-size controller shared by every DOP853 loop: (next |h|, accepted) after an attempt of error ``err``.

    Accepted (err < 1): grow by SAFETY err^(-1/8) up to MAX_FACTOR (not at all right after a rejection); a step
    shortened to reach the interval's end (``clipped``) says nothing against the proposal ``h_prop``.
    Rejected: shrink, at most by MIN_FACTOR (by MIN_FACTOR when err is not finite)."""
    if np.isfinite(err) and err < 1.0:
        if err == 0.0:
            factor = _MAX_FACTOR
        else:
            factor = min(_MAX_FACTOR, _SAFETY * err**_ERROR_EXPONENT)
        if rejected:
            factor = min(1.0, factor)
        h_abs *= factor
        if clipped and not rejected:
            h_abs = max(h_abs, h_prop)
        return h_abs, True
    if np.isfinite(err):
        return h_abs * max(_MIN_FACTOR, _SAFETY * err**_ERROR_EXPONENT), False
    return h_abs * _MIN_FACTOR, False


@njit(inline="always")
def _all_finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit
def _max_abs(x):
    m = 0.0
    for i in range(x.shape[0]):
        a = abs(x[i])
        if a > m:
            m = a
    return m


@njit
def _grow(t_nodes, y_nodes, dense, cap):
    new_cap = 2 * cap
    n = y_nodes.shape[1]
    t2 = np.empty(new_cap + 1)
    y2 = np.empty((new_cap + 1, n))
    d2 = np.empty((new_cap, _N_DENSE, n))
    # explicit loops: numba's broadcasting slice assignment drags in string-formatting
    # code that costs seconds of compile time in every process
    for k in range(cap + 1):
        t2[k] = t_nodes[k]
        for i in range(n):
            y2[k, i] = y_nodes[k, i]
    for k in range(cap):
        for r in range(_N_DENSE):
            for i in range(n):
                d2[k, r, i] = dense[k, r, i]
    return t2, y2, d2, new_cap


@njit
def _trim(t_nodes, y_nodes, dense, m):
    n = y_nodes.shape[1]
    t2 = np.empty(m + 1)
    y2 = np.empty((m + 1, n))
    d2 = np.empty((m, _N_DENSE, n))
    for k in range(m + 1):
        t2[k] = t_nodes[k]
        for i in range(n):
            y2[k, i] = y_nodes[k, i]
    for k in range(m):
        for r in range(_N_DENSE):
            for i in range(n):
                d2[k, r, i] = dense[k, r, i]
    return t2, y2, d2


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def _attempt_steps(rhs, t, t_end, y, h_abs, direction, args, K, ytmp, y_new, rtol, atol, max_attempts, n_attempts,
                   fsal, keep_proposal):
    """Attempt DOP853 steps from (t, y) towards t_end until one is accepted: the step loop every integrator shares.

    The first attempt has |h| = max(h_abs, the smallest step at t); a step that would pass t_end is shortened
    to land on it.  ``fsal``: attempts by :func:`_rk_step` (K[12] = f(t_new, y_new), 12 RHS) or by
    :func:`_rk_stages` (11 RHS, no FSAL stage); ``keep_proposal``: a shortened last step keeps the
    controller's proposal (see :func:`_step_control`).  K[0] must hold f(t, y).

    Returns (status, accepted, t_new, h, h_next, n_rhs, n_attempts, n_rejected): the accepted step
    (t_new, h, y_new and K filled) and the next |h|; not accepted: ``status`` says why (more than
    ``max_attempts`` attempts in all, or a step below the smallest one).
    """
    min_step = 10.0 * abs(np.nextafter(t, direction * np.inf) - t)
    if h_abs < min_step:
        h_abs = min_step
    rejected = False
    t_new = t
    h = 0.0
    n_rhs = 0
    n_rejected = 0
    while True:
        if n_attempts >= max_attempts:
            return STATUS_MAX_STEPS, False, t_new, h, h_abs, n_rhs, n_attempts, n_rejected
        if not (h_abs >= min_step):  # also catches NaN
            return STATUS_STEP_UNDERFLOW, False, t_new, h, h_abs, n_rhs, n_attempts, n_rejected
        h_prop = h_abs
        h = h_abs * direction
        t_new = t + h
        clipped = False
        if direction * (t_new - t_end) > 0.0:
            t_new = t_end
            clipped = True
        h = t_new - t
        h_abs = abs(h)
        if fsal:
            err = _rk_step(rhs, t, y, h, args, K, ytmp, y_new, rtol, atol)
            n_rhs += _N_STAGES
        else:
            err = _rk_stages(rhs, t, y, h, args, K, ytmp, y_new, rtol, atol)
            n_rhs += _N_STAGES - 1
        n_attempts += 1
        h_abs, accepted = _step_control(err, h_abs, h_prop, rejected, clipped and keep_proposal)
        if accepted:
            return STATUS_SUCCESS, True, t_new, h, h_abs, n_rhs, n_attempts, n_rejected
        rejected = True
        n_rejected += 1


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def dop853_solve(rhs, t0, t1, y0, args, rtol, atol, max_steps, max_norm, first_step):
    """Integrate y' = rhs(t, y, args) from t0 to t1 (t1 < t0 allowed) with dense output.

    rhs(t, y, args, out) is a jitted function writing dy/dt into out.  rtol, atol:
    scalars.  max_steps bounds the number of step attempts (accepted + rejected).
    max_norm: blow-up threshold on max|y|.  first_step <= 0 selects it automatically.

    Returns (status, t_nodes (m+1,), y_nodes (m+1, n), dense_coeffs (m, 8, n),
    n_steps=m, n_rhs, n_rejected).  status: 0 success, 1 max_steps, 2 blow-up,
    3 step underflow / non-finite.  On failure the arrays cover the integrated part.
    """
    n = y0.shape[0]
    direction = 1.0 if t1 >= t0 else -1.0
    cap = 64
    t_nodes = np.empty(cap + 1)
    y_nodes = np.empty((cap + 1, n))
    dense = np.empty((cap, _N_DENSE, n))
    K = np.empty((_N_STAGES_EXTENDED, n))
    y = np.empty(n)
    y_new = np.empty(n)
    ytmp = np.empty(n)
    for i in range(n):
        y[i] = y0[i]
        y_nodes[0, i] = y0[i]
    t_nodes[0] = t0
    n_steps = 0
    n_rhs = 0
    n_rejected = 0
    status = STATUS_SUCCESS

    if not _all_finite(y):
        status = STATUS_STEP_UNDERFLOW
    elif _max_abs(y) > max_norm:
        status = STATUS_BLOW_UP
    elif t1 != t0:
        rhs(t0, y, args, K[0])
        n_rhs += 1
        if not _all_finite(K[0]):
            status = STATUS_STEP_UNDERFLOW
        else:
            if first_step > 0.0:
                h_abs = min(first_step, abs(t1 - t0))
            else:
                h_abs = _select_initial_step(
                    rhs, t0, y, K[0], args, t1, direction, rtol, atol, ytmp, K[1]
                )
                n_rhs += 1
            t = t0
            n_attempts = 0
            while direction * (t - t1) < 0.0:
                status, accepted, t_new, h, h_abs, k_rhs, n_attempts, k_rej = _attempt_steps(
                    rhs, t, t1, y, h_abs, direction, args, K, ytmp, y_new, rtol, atol, max_steps, n_attempts,
                    True, False)
                n_rhs += k_rhs
                n_rejected += k_rej
                if not accepted:
                    break
                if n_steps == cap:
                    t_nodes, y_nodes, dense, cap = _grow(t_nodes, y_nodes, dense, cap)
                _dense_coeffs_step(rhs, t, y, y_new, h, args, K, ytmp, dense[n_steps])
                n_rhs += _N_STAGES_EXTENDED - _N_STAGES - 1
                n_steps += 1
                t = t_new
                for i in range(n):
                    y[i] = y_new[i]
                    y_nodes[n_steps, i] = y_new[i]
                    K[0, i] = K[_N_STAGES, i]
                t_nodes[n_steps] = t
                if not (_all_finite(y) and _all_finite(K[0])):
                    status = STATUS_STEP_UNDERFLOW
                    break
                if _max_abs(y) > max_norm:
                    status = STATUS_BLOW_UP
                    break
    t_out, y_out, d_out = _trim(t_nodes, y_nodes, dense, n_steps)
    return status, t_out, y_out, d_out, n_steps, n_rhs, n_rejected


@njit
def _find_interval(t_nodes, t):
    """Index k with t between t_nodes[k] and t_nodes[k+1] (either ordering), clamped."""
    m = t_nodes.shape[0] - 1
    if m <= 1:
        return 0
    d = 1.0 if t_nodes[m] >= t_nodes[0] else -1.0
    s = d * t
    lo = 0
    hi = m  # invariant: answer in [lo, hi-1]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if d * t_nodes[mid] <= s:
            lo = mid
        else:
            hi = mid
    return lo


@njit
def _dense_eval_step(t_nodes, dense_coeffs, k, t, out):
    n = dense_coeffs.shape[2]
    t_old = t_nodes[k]
    h = t_nodes[k + 1] - t_old
    x = (t - t_old) / h
    xm = 1.0 - x
    for i in range(n):
        acc = 0.0
        for r in range(_INTERPOLATOR_POWER):
            acc += dense_coeffs[k, _INTERPOLATOR_POWER - r, i]
            if r % 2 == 0:
                acc *= x
            else:
                acc *= xm
        out[i] = acc + dense_coeffs[k, 0, i]


@njit
def dense_eval(t_nodes, dense_coeffs, t, out):
    """Dense output y(t) into out (n,); nodes may be ascending or descending.

    Outside the node span the end polynomial is extrapolated (no check here).  With
    zero steps (t0 == t1) nothing is written.
    """
    if dense_coeffs.shape[0] == 0:
        return
    k = _find_interval(t_nodes, t)
    _dense_eval_step(t_nodes, dense_coeffs, k, t, out)


@njit
def dense_eval_many(t_nodes, dense_coeffs, ts, out):
    """Dense output at each ts[j] into out[j, :]."""
    if dense_coeffs.shape[0] == 0:
        return
    for j in range(ts.shape[0]):
        k = _find_interval(t_nodes, ts[j])
        _dense_eval_step(t_nodes, dense_coeffs, k, ts[j], out[j])


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def dop853_advance(rhs, t, t_end, y, args, rtol, atol, h_guess):
    """Integrate from t to t_end without dense output (e.g. one zero-order-hold period).

    y is not modified.  h_guess: |h| to try first (pass the previous call's h_next;
    <= 0 selects it automatically).  Returns (status, y_new, h_next, n_rhs, n_steps);
    h_next is the controller's proposal for the following interval: when the last
    step was shortened to land on t_end, the unshortened proposal is kept, so a
    short final step does not shrink the next interval's first step.
    Status 0 success, 2 never (no max_norm here), 3 underflow / non-finite;
    at most 100000 attempts per call (status 1 beyond).
    """
    n = y.shape[0]
    direction = 1.0 if t_end >= t else -1.0
    K = np.empty((_N_STAGES + 1, n))
    yc = np.empty(n)
    y_new = np.empty(n)
    ytmp = np.empty(n)
    for i in range(n):
        yc[i] = y[i]
    n_rhs = 0
    n_steps = 0
    if t_end == t:
        return STATUS_SUCCESS, yc, h_guess, n_rhs, n_steps
    rhs(t, yc, args, K[0])
    n_rhs += 1
    if not _all_finite(K[0]):
        return STATUS_STEP_UNDERFLOW, yc, h_guess, n_rhs, n_steps
    if h_guess > 0.0:
        h_abs = h_guess
    else:
        h_abs = _select_initial_step(
            rhs, t, yc, K[0], args, t_end, direction, rtol, atol, ytmp, K[1]
        )
        n_rhs += 1
    n_attempts = 0
    status = STATUS_SUCCESS
    while direction * (t - t_end) < 0.0:
        status, accepted, t_new, _, h_abs, k_rhs, n_attempts, _ = _attempt_steps(
            rhs, t, t_end, yc, h_abs, direction, args, K, ytmp, y_new, rtol, atol, 100000, n_attempts, True, True)
        n_rhs += k_rhs
        if not accepted:
            break
        n_steps += 1
        t = t_new
        for i in range(n):
            yc[i] = y_new[i]
            K[0, i] = K[_N_STAGES, i]
        if not (_all_finite(yc) and _all_finite(K[0])):
            status = STATUS_STEP_UNDERFLOW
            break
    return status, yc, h_abs, n_rhs, n_steps


@njit(inline="always")
def _error_norm_stages(y, y_new, h, K, rtol, atol, e):
    """:func:`_error_norm` from K[0:12] only (the E3/E5 weights of K[12] are zero): no FSAL stage needed.
    ``e`` (n,): scratch (the stages' input, free once they are made)."""
    n = y.shape[0]
    _weighted_stages(_E5, K, _N_STAGES, e)
    e5s = 0.0
    for i in range(n):
        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
        v = e[i] / sc
        e5s += v * v
    _weighted_stages(_E3, K, _N_STAGES, e)
    e3s = 0.0
    for i in range(n):
        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
        v = e[i] / sc
        e3s += v * v
    if e5s == 0.0 and e3s == 0.0:
        return 0.0
    return abs(h) * e5s / np.sqrt((e5s + 0.01 * e3s) * n)


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def _rk_stages(rhs, t, y, h, args, K, ytmp, y_new, rtol, atol):
    """One DOP853 attempt without the FSAL stage: K[1:12], y_new and the error norm (11 RHS evaluations)."""
    for s in range(1, _N_STAGES):
        _stage_input(y, h, K, s, ytmp)
        rhs(t + _C[s] * h, ytmp, args, K[s])
    _solution_update(y, h, K, y_new)
    return _error_norm_stages(y, y_new, h, K, rtol, atol, ytmp)


def hold_workspace(n: int) -> tuple:
    """Scratch arrays of :func:`dop853_hold` for a state of size n: (stages (12, n), y_stage (n,), y_new (n,))."""
    return np.empty((_N_STAGES, n)), np.empty(n), np.empty(n)


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def dop853_hold(rhs, t, t_end, y, args, rtol, atol, h_guess, work):
    """Integrate y from t to t_end IN PLACE, for an input held constant over the interval (zero-order hold).

    The same accepted steps, step-size control and results as
    :func:`dop853_advance` (bit for bit), but for the loops that call it once
    per sample period: the scratch arrays come from ``work``
    (:func:`hold_workspace`, allocated once per run), and the FSAL evaluation
    f(t_new, y_new) is made only when another step follows in the same
    interval: at t_end the input changes, so the next interval starts with a
    fresh f(t_end, y) anyway, and a rejected attempt needs none.  A
    single-step interval costs 12 RHS evaluations instead of 13.

    h_guess: |h| to try first (the previous call's h_next; <= 0 selects it
    automatically).  Returns (status, h_next, n_rhs, n_steps); status 0
    success, 1 more than 100000 attempts, 3 underflow / non-finite state or
    f(t, y).  On failure y holds the last accepted state.
    """
    K, ytmp, y_new = work
    n = y.shape[0]
    direction = 1.0 if t_end >= t else -1.0
    n_rhs = 0
    n_steps = 0
    if t_end == t:
        return STATUS_SUCCESS, h_guess, n_rhs, n_steps
    rhs(t, y, args, K[0])
    n_rhs += 1
    if not _all_finite(K[0]):
        return STATUS_STEP_UNDERFLOW, h_guess, n_rhs, n_steps
    if h_guess > 0.0:
        h_abs = h_guess
    else:
        h_abs = _select_initial_step(rhs, t, y, K[0], args, t_end, direction, rtol, atol, ytmp, K[1])
        n_rhs += 1
    n_attempts = 0
    status = STATUS_SUCCESS
    while direction * (t - t_end) < 0.0:
        status, accepted, t_new, _, h_abs, k_rhs, n_attempts, _ = _attempt_steps(
            rhs, t, t_end, y, h_abs, direction, args, K, ytmp, y_new, rtol, atol, 100000, n_attempts, False, True)
        n_rhs += k_rhs
        if not accepted:
            break
        n_steps += 1
        t = t_new
        for i in range(n):
            y[i] = y_new[i]
        if not _all_finite(y):
            status = STATUS_STEP_UNDERFLOW
            break
        if direction * (t - t_end) < 0.0:  # another step in this interval: FSAL
            rhs(t, y, args, K[0])
            n_rhs += 1
            if not _all_finite(K[0]):
                status = STATUS_STEP_UNDERFLOW
                break
    return status, h_abs, n_rhs, n_steps


@njit
def hold_many_workspace(B, n):
    """Scratch of :func:`dop853_hold_many` for B states of size n: stages (B, 12, n), y_stage and y_new (B, n),
    and the per-state step bookkeeping; compiled, so that a compiled loop makes it too."""
    return (np.empty((B, _N_STAGES, n)), np.empty((B, n)), np.empty((B, n)), np.empty((B, 7)),
            np.zeros(B, np.int64), np.zeros(B, np.int64), np.zeros(B, np.bool_))


@_numba_njit  # not cached: it takes rhs (see module docstring); cached through its callers
def dop853_hold_many(rhs_of, bundle, t, t_end, Y, rtol, atol, H, work, live, status, n_rhs, n_steps):
    """:func:`dop853_hold` on every state b with ``live[b]`` (``Y[b]`` in place, ``H[b]`` its h_guess in and its
    h_next out; ``status``, ``n_rhs``, ``n_steps`` (B,) written), in lockstep.

    Each round makes one attempt for every state still short of t_end: its stages one after the other, each
    stage for all the states before the next (``rhs_of(t, y, b, bundle, out)``: state b's right-hand side).  A
    state's attempts, step sizes, rejections and arithmetic are :func:`dop853_hold`'s (the same kernels in
    the same order: the same bits); only the evaluations of different states are interleaved, so that they
    overlap in the processor instead of each waiting on its own previous stage.
    """
    K, ytmp, y_new, real, n_att, phase, rejected = work  # phase: 0 done, 1 attempting
    B, n = Y.shape
    direction = 1.0 if t_end >= t else -1.0
    # real[b]: t, h_abs, min_step, h (signed) of the attempt, t_new, h_prop, clipped (0 or 1)
    for b in range(B):
        status[b] = STATUS_SUCCESS
        n_rhs[b] = 0
        n_steps[b] = 0
        phase[b] = 0
        real[b, 1] = H[b]
        if not live[b] or t_end == t:
            continue
        yb = Y[b]
        rhs_of(t, yb, b, bundle, K[b, 0])
        n_rhs[b] += 1
        if not _all_finite(K[b, 0]):
            status[b] = STATUS_STEP_UNDERFLOW
            continue
        if H[b] > 0.0:
            h_abs = H[b]
        else:
            h0 = _initial_step_probe(t, yb, K[b, 0], t_end, direction, rtol, atol, ytmp[b])  # _select_initial_step
            rhs_of(t + h0 * direction, ytmp[b], b, bundle, K[b, 1])
            h_abs = _initial_step_from_probe(t, yb, K[b, 0], K[b, 1], h0, t_end, rtol, atol)
            n_rhs[b] += 1
        real[b, 0] = t
        min_step = 10.0 * abs(np.nextafter(t, direction * np.inf) - t)  # _attempt_steps' start
        real[b, 1] = h_abs if h_abs >= min_step else min_step
        real[b, 2] = min_step
        rejected[b] = False
        n_att[b] = 0
        phase[b] = 1
    while True:
        attempting = 0
        for b in range(B):  # each state's next attempt, as _attempt_steps sizes it
            if phase[b] != 1:
                continue
            if n_att[b] >= 100000:
                status[b] = STATUS_MAX_STEPS
                phase[b] = 0
                continue
            h_abs = real[b, 1]
            if not (h_abs >= real[b, 2]):  # also catches NaN
                status[b] = STATUS_STEP_UNDERFLOW
                phase[b] = 0
                continue
            tb = real[b, 0]
            real[b, 5] = h_abs
            t_new = tb + h_abs * direction
            real[b, 6] = 0.0
            if direction * (t_new - t_end) > 0.0:
                t_new = t_end
                real[b, 6] = 1.0
            real[b, 3] = t_new - tb
            real[b, 4] = t_new
            attempting += 1
        if attempting == 0:
            break
        for s in range(1, _N_STAGES):  # _rk_stages, one stage for all the attempting states at a time
            for b in range(B):
                if phase[b] == 1:
                    h = real[b, 3]
                    _stage_input(Y[b], h, K[b], s, ytmp[b])
                    rhs_of(real[b, 0] + _C[s] * h, ytmp[b], b, bundle, K[b, s])
        for b in range(B):
            if phase[b] != 1:
                continue
            h = real[b, 3]
            _solution_update(Y[b], h, K[b], y_new[b])
            err = _error_norm_stages(Y[b], y_new[b], h, K[b], rtol, atol, ytmp[b])
            n_rhs[b] += _N_STAGES - 1
            n_att[b] += 1
            t_new = real[b, 4]
            h_abs, accepted = _step_control(err, abs(h), real[b, 5], rejected[b], real[b, 6] == 1.0)
            real[b, 1] = h_abs
            if not accepted:
                rejected[b] = True
                continue
            n_steps[b] += 1
            real[b, 0] = t_new
            yb = Y[b]
            for i in range(n):
                yb[i] = y_new[b, i]
            if not _all_finite(yb):
                status[b] = STATUS_STEP_UNDERFLOW
                phase[b] = 0
                continue
            if direction * (t_new - t_end) < 0.0:  # another step in this interval: FSAL, a new _attempt_steps
                rhs_of(t_new, yb, b, bundle, K[b, 0])
                n_rhs[b] += 1
                if not _all_finite(K[b, 0]):
                    status[b] = STATUS_STEP_UNDERFLOW
                    phase[b] = 0
                    continue
                min_step = 10.0 * abs(np.nextafter(t_new, direction * np.inf) - t_new)
                if real[b, 1] < min_step:
                    real[b, 1] = min_step
                real[b, 2] = min_step
                rejected[b] = False
            else:
                phase[b] = 0
    for b in range(B):
        if live[b]:
            H[b] = real[b, 1]
    return 0


# ---------------------------------------------------------------------------
# Python-level wrapper
# ---------------------------------------------------------------------------
_MESSAGES = (
    "The solver successfully reached the end of the integration interval.",
    "Maximum number of step attempts exceeded.",
    "Solution blew up: max|y| exceeded max_norm.",
    "Step size underflow or non-finite values in the solution or right-hand side.",
)


@dataclass(frozen=True)
class OdeStats:
    """Work counters of one integration."""

    n_steps: int
    n_rhs: int
    n_rejected: int


@dataclass(frozen=True, eq=False)
class OdeSolution:
    """Result of :func:`integrate` with DOP853 dense output.

    ``t_nodes`` run from ``t0`` towards ``t1`` (descending for backward integration);
    on failure they stop where integration stopped.  Call with scalar or array t.
    """

    status: str
    message: str
    t0: float
    t1: float
    t_nodes: np.ndarray
    y_nodes: np.ndarray
    stats: OdeStats
    dense_coeffs: np.ndarray

    @property
    def success(self) -> bool:
        """True when the integration reached its end time."""
        return self.status == "success"

    @property
    def y_final(self) -> np.ndarray:
        """State at the last node (t1 on success)."""
        return self.y_nodes[-1].copy()

    @property
    def t_final(self) -> float:
        """The time the integration reached."""
        return float(self.t_nodes[-1])

    def __call__(self, t):
        """The dense-output state at time(s) ``t``."""
        t_arr = np.asarray(t, dtype=np.float64)
        lo = min(self.t_nodes[0], self.t_nodes[-1])
        hi = max(self.t_nodes[0], self.t_nodes[-1])
        if t_arr.size and (np.any(~(t_arr >= lo)) or np.any(~(t_arr <= hi))):
            raise ValueError(
                f"t outside the integrated span [{lo}, {hi}] of this solution"
            )
        n = self.y_nodes.shape[1]
        if self.dense_coeffs.shape[0] == 0:  # zero-length span: constant
            if t_arr.ndim == 0:
                return self.y_nodes[0].copy()
            return np.tile(self.y_nodes[0], (t_arr.size, 1)).reshape(t_arr.shape + (n,))
        if t_arr.ndim == 0:
            out = np.empty(n)
            dense_eval(self.t_nodes, self.dense_coeffs, float(t_arr), out)
            return out
        flat = np.ascontiguousarray(t_arr.ravel())
        out = np.empty((flat.size, n))
        dense_eval_many(self.t_nodes, self.dense_coeffs, flat, out)
        return out.reshape(t_arr.shape + (n,))


def integrate(
    rhs,
    t0: float,
    t1: float,
    y0,
    args=(),
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = 200_000,
    max_norm: float = 1e8,
    first_step: float = 0.0,
) -> OdeSolution:
    """Integrate ``y' = rhs(t, y, args)`` from t0 to t1 with compiled DOP853.

    ``rhs(t, y, args, out)`` must be a numba ``@njit`` function.  ``t1 < t0``
    integrates backward.  Failures are reported in ``status`` (never raised).
    """
    y0 = np.ascontiguousarray(y0, dtype=np.float64)
    if y0.ndim != 1:
        raise ValueError("y0 must be 1-D")
    if not (rtol > 0 and atol >= 0):
        raise ValueError("need rtol > 0 and atol >= 0")
    status, t_nodes, y_nodes, dense, n_steps, n_rhs, n_rej = dop853_solve(
        rhs,
        float(t0),
        float(t1),
        y0,
        args,
        float(rtol),
        float(atol),
        int(max_steps),
        float(max_norm),
        float(first_step),
    )
    return OdeSolution(
        status=STATUS_NAMES[status],
        message=_MESSAGES[status],
        t0=float(t0),
        t1=float(t1),
        t_nodes=t_nodes,
        y_nodes=y_nodes,
        stats=OdeStats(int(n_steps), int(n_rhs), int(n_rej)),
        dense_coeffs=dense,
    )
