"""Closed-loop simulation of the plant under Eq. (13), u = u_ff + K(t) e (paper Sec. 4.2).

The controller is digital with a zero-order hold.  At each sample instant t_k
it measures the joint angles (plus optional uniform noise, optionally
rounded to the encoder resolution) and a joint velocity (the exact plant
velocity, or the testbed's filtered backward difference of the measured
angles, Sec. 4.1), computes

    u_k = u_ff(t_k) + Kp(t_k) (theta_d(t_k) - theta_k) + Kd(t_k) (theta_d'(t_k) - v_k),

optionally saturates it, and holds it while the plant ``M q'' + h + D q' + K q = W u``
(Eq. 2) is integrated over [t_k, t_{k+1}] with the compiled DOP853
(:func:`flexopt.numerics.ode.dop853_hold_many`, the steps of `dop853_hold`).  The whole sample loop runs in
numba (:mod:`flexopt.simulation.compiled`, compiled once and cached on disk).  With
``sample_period=None`` the control is continuous in time and the
plant is integrated by :func:`scipy.integrate.solve_ivp` with a Python
callback (slow; for checks).

Sampling period. The testbed sampled at 5 ms, but in this model the paper's
constant gains (Kp = 13, 10; Kd = 0.2, 0.2) are unstable at 5 ms with ANY of
the velocity signals offered here: at high frequency joint 2 is a small
inertia J_2 = 1/(M^-1)_22 ~ 4.5e-4 kg m^2 (Table 1's hub plus what two
clamped modes leave), sampled PD on it needs Kp Ts / 2 < Kd < 2 J_2 / Ts
(0.025 < Kd_2 < 0.18 at 5 ms for a pure inertia; 0.03-0.155 in the full
model), and a low-pass filtered difference only adds lag (spectral radius
1.12-1.34 at 5 ms for cutoffs 1 Hz-inf, against 1.56 with the exact
velocity, and no Kd_2 at all works with Kp_2 = 10; see
:mod:`~flexopt.simulation.stability`). The default is therefore
``sample_period = 2 ms`` with the exact velocity: the largest period (0.5 ms
grid) at which the paper's gains keep a factor >= 2 of gain margin in both
Kp and Kd on the nominal and the paper-disturbed plant along the motion (the
loop stays stable up to 4 ms, with 3 % of Kd margin there). The testbed-like
estimate (``velocity="difference"``) is stable with the paper's gains for
cutoffs >= 20 Hz at 1 ms and >= 50 Hz (or no filter) at 2 ms, and with no
cutoff from 3 ms on. Each run records the spectral radius of its linearised
sampled loop (``Metrics.sampled_spectral_radius``) and warns when it is >=
1.

Like the paper, the plant starts from REST at Theta_d(t0) (Q = 0, zero
velocities; under gravity Q at its own static equilibrium Q_eq(Theta)),
plus the perturbation's initial errors, while the desired elastic
trajectory starts at Q_d(t0) != Q_eq: the joint feedback has to absorb that
initial elastic error.  Under gravity the residual vibration is measured
from the plant's static sag at Theta_f.

Desired sources: anything with ``t0``, ``tf`` and ``desired(t) -> DesiredMotion``
(the control layer's :class:`~flexopt.control.recursion.RecursionResult`, or
the rigid sources of :mod:`flexopt.simulation.baselines`).  Optional
attributes used when present: ``ok``/``status``/``message`` (a failed plan is
reported, not simulated), ``e2``, ``peak_deflection_ratio``, ``model`` (the
planning model, for the desired tip deflection in metres).
"""
from __future__ import annotations

import time

import numpy as np

from ..model.dynamics import ArmModel
from ..trajectories.base import JointTrajectory, eval_ppoly
from .loop import (MAX_SAMPLE_PERIOD, SIMULATION_STATUSES, SUCCESS, VELOCITY_ESTIMATES, RunSummary, SimulationOptions,
                   SimulationResult, SimulationStats, blow_up, check_setup, desired_tip, empty_result,
                   finish_result, goal, integrator_failed, sample_grid, source_ok, velocity_estimate,
                   zoh_velocity_gain_limit)
from .perturbation import Perturbation
from .prepared import prepared_loop

__all__ = ["MAX_SAMPLE_PERIOD", "SimulationOptions", "SimulationStats", "SimulationResult", "RunSummary", "simulate",
           "velocity_estimate", "zoh_velocity_gain_limit", "check_setup", "VELOCITY_ESTIMATES",
           "SIMULATION_STATUSES"]


# ---------------------------------------------------------------------------- public API
def simulate(plant: ArmModel, desired_source, gain, options: SimulationOptions = SimulationOptions(),
             perturbation: Perturbation | None = None) -> SimulationResult:
    """Simulate the plant under Eq. (13), u = u_ff + K(t) e, from rest at Theta_d(t0) to t_f + t_after.

    With a sampled controller this is
    ``ClosedLoop(desired_source, gain, options).simulate(plant, perturbation)``
    (:class:`~flexopt.simulation.prepared.ClosedLoop`), with the preparation
    (desired motion and gains sampled on the controller grid) memoised per
    (source, gain, options): a plan run on several plants is sampled once.

    Parameters
    ----------
    plant : ArmModel
        The simulated arm.  The perturbation's parameter errors (tip mass, EI,
        damping) are applied to it here, so pass the NOMINAL plant together
        with e.g. ``Perturbation.paper()``.
    desired_source
        ``desired(t) -> DesiredMotion`` (theta, dtheta, u_ff on a time grid),
        plus ``t0``, ``tf``: a RecursionResult or a baseline source.
    gain
        ``sample(t_grid)`` giving ``Kp``, ``Kd`` (len, n): ConstantGain or ScheduledGain.
    options : SimulationOptions
    perturbation : Perturbation or None
        Parameter errors, initial-state errors and measurement noise.

    Returns
    -------
    SimulationResult
        Never raises on integrator failure or blow-up: see ``status``.
    """
    if not isinstance(options, SimulationOptions):
        raise TypeError(f"options must be SimulationOptions, got {type(options).__name__}")
    if options.sample_period is not None:
        return prepared_loop(desired_source, gain, options).simulate(plant, perturbation)
    pert = perturbation if perturbation is not None else Perturbation()
    plant_p = pert.plant(plant)
    t0, tf = float(desired_source.t0), float(desired_source.tf)
    ok, why = source_ok(desired_source)
    theta_f = goal(desired_source, ok, plant.n)
    if theta_f.size != plant.n:
        raise ValueError(f"desired motion has {theta_f.size} joints, the plant has {plant.n}")
    if not ok:
        return empty_result(plant_p, options, perturbation, why, theta_f, t0, tf,
                             getattr(desired_source, "e2", None))
    check_setup(options, pert)
    err = pert.initial_error(plant_p)
    return _simulate_continuous(plant_p, desired_source, gain, options, perturbation, err, t0, tf, theta_f)


def _pointwise_reference(source, n: int):
    """t -> (theta_d, theta_d', u_ff) at one time; compiled fast path for sources with ``feedforward_at``."""
    traj = getattr(source, "trajectory", None)
    if hasattr(source, "feedforward_at") and isinstance(traj, JointTrajectory):
        x, c = traj.breakpoints, traj.coefficients

        def compiled_reference(t):
            th, dth, ddth = np.empty(n), np.empty(n), np.empty(n)
            eval_ppoly(x, c, float(t), th, dth, ddth)
            return th, dth, np.asarray(source.feedforward_at(float(t)), float)
        return compiled_reference

    def reference(t):
        d = source.desired(np.array([t]))
        return (np.asarray(d.theta, float).reshape(-1), np.asarray(d.dtheta, float).reshape(-1),
                np.asarray(d.u_ff, float).reshape(-1))
    return reference


def _simulate_continuous(plant, source, gain, options, perturbation, err, t0, tf, theta_f):
    from scipy.integrate import solve_ivp

    n, N = plant.n, plant.N
    lim = options.torque_limits(n)
    t_end = tf + options.t_after
    t_out = sample_grid(t0, t_end, options.effective_output_period)
    t_out = t_out[t_out <= t_end + 1e-12]
    if t_out[-1] < t_end:
        t_out = np.append(t_out, t_end)
    counter = {"rhs": 0}
    reference = _pointwise_reference(source, n)

    def control(t, y):
        th_d, dth_d, u_ff = reference(t)
        Kp, Kd = gain.at(t)
        u = u_ff + np.asarray(Kp) * (th_d - y[:n]) + np.asarray(Kd) * (dth_d - y[N:N + n])
        return np.clip(u, -lim, lim)

    def fun(t, z):
        counter["rhs"] += 1
        y = z[:-1]
        u = control(t, y)
        dy = plant.rhs(t, y, u)
        return np.append(dy, u @ y[N:N + n])

    z0 = np.zeros(2 * N + 1)
    z0[:n] = np.asarray(source.desired(np.array([t0])).theta).reshape(-1) + err.dtheta0
    z0[n:N] = plant.static_equilibrium(z0[:n]) + err.dq0  # at rest: Q = Q_eq (0 without gravity)

    def blow(t, z):
        return options.max_norm - np.max(np.abs(z[:-1]))

    blow.terminal = True
    t_start = time.perf_counter()
    sol = solve_ivp(fun, (t0, t_end), z0, method="DOP853", t_eval=t_out, rtol=options.rtol,
                    atol=options.atol, events=blow)
    seconds = time.perf_counter() - t_start
    if sol.status == 0:
        stop = SUCCESS
    elif sol.status == 1:
        stop = blow_up(float(sol.t_events[0][0]), options.max_norm)
    else:
        stop = integrator_failed(f"integrator failed: {sol.message}", float(sol.t[-1]) if sol.t.size else None)
    t = sol.t
    Z = sol.y.T
    Y, work = Z[:, :-1], Z[:, -1]
    U = np.array([control(tk, yk) for tk, yk in zip(t, Y)]).reshape(t.size, n)
    d = source.desired(t)
    thd = np.asarray(d.theta, float).reshape(t.size, n)
    dthd = np.asarray(d.dtheta, float).reshape(t.size, n)
    Q_d = np.asarray(d.Q, float).reshape(t.size, -1)
    stats = SimulationStats(int(t.size), 0, int(sol.nfev), 0, float(seconds))  # solve_ivp does not count steps
    return finish_result(plant, options, perturbation, t, Y, U, thd, dthd, desired_tip(source, plant, Q_d), work,
                   stop, stats, t0, tf, theta_f, 1, getattr(source, "e2", None),
                   getattr(source, "peak_deflection_ratio", None))
