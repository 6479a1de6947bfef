"""A simulated lab: an exported reference run on a plant through the ideal sampled loop, and what its
sensors saw written as a rosbag2 -- the lab half of the round trip, for tests and benchmarks.

:func:`run_reference` replays an export (as a controller would receive it: Theta_d, Theta_d', u_ff on
the export's grid, held) on a plant (:class:`~flexopt.model.dynamics.ArmModel` of the true arm, which may
carry joint friction, and a :class:`~flexopt.simulation.Perturbation`: parameter errors, initial errors,
encoder noise) under Eq. (13) with the given gain, every sample stored.

:func:`write_recorded_bag` writes what the sensors saw, as a real recorder would: ``sensor_msgs/JointState``
on the joint-states topic (header stamps at the sample times plus a uniform jitter; the measured angle,
velocity and the commanded torque), the strain gauges' ``std_msgs/Float64MultiArray`` (the tip deflections
with uniform noise, stamped by the bag on arrival: the sample time plus a small latency), and the
``std_msgs/String`` naming the reference's sha256 at the motion's start; ``drop`` message indices are left
out (a dropped message).  Wall-clock stamps start at ``epoch`` (s).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..model.dynamics import ArmModel
from ..simulation import Perturbation, SimulationOptions, simulate
from ..simulation.loop import SimulationResult
from .exports import ExportedReference
from .exports.rosbag2 import open_writer, typestore
from .specs import RecordSpec

__all__ = ["LabNoise", "run_reference", "write_recorded_bag", "EPOCH"]

EPOCH = 1_766_000_000.0
"""Default wall-clock time (s since 1970) of a simulated record's motion start."""


@dataclass(frozen=True)
class LabNoise:
    """What a recorder adds: ``tip_noise`` (m, uniform half-width of the strain gauges), ``jitter`` (header
    stamp jitter, uniform half-width in sample periods), ``latency`` (s, the strain messages' arrival after
    the sample), ``drop`` (JointState message indices left out), ``seed``."""

    tip_noise: float = 1e-4
    jitter: float = 0.05
    latency: float = 2e-4
    drop: tuple[int, ...] = ()
    seed: int = 0


def run_reference(ref: ExportedReference, plant: ArmModel, gain, options: SimulationOptions,
                  perturbation: Perturbation | None = None) -> SimulationResult:
    """The ideal sampled loop on ``plant`` driven by the export's samples (its own rate), every sample stored."""
    Ts = 1.0 / ref.rate
    opts = replace(options, sample_period=Ts, output_period=Ts)
    res = simulate(plant, ref.replay_source(plant.ne), gain, opts, perturbation)
    if not res.ok:
        raise RuntimeError(f"the lab run failed: {res.status}: {res.message}")
    return res


def write_recorded_bag(path, run: SimulationResult, ref: ExportedReference, noise: LabNoise = LabNoise(),
                       spec: RecordSpec | None = None, storage: str = "sqlite3", epoch: float = EPOCH) -> Path:
    """Write what the sensors of ``run`` saw as a rosbag2 at the new ``path`` (module docstring)."""
    spec = spec if spec is not None else RecordSpec()
    ts = typestore()
    T = ts.types
    rng = np.random.default_rng(int(noise.seed))
    Ts = 1.0 / ref.rate
    k = run.t.size
    t_ns = int(round(epoch * 1e9)) + np.rint(np.arange(k) * Ts * 1e9).astype(np.int64)  # integer ns: exact
    stamps = t_ns + np.rint(rng.uniform(-1.0, 1.0, k) * noise.jitter * Ts * 1e9).astype(np.int64)
    theta = run.theta_meas if run.theta_meas is not None else run.theta
    dtheta = run.dtheta_meas if run.dtheta_meas is not None else run.dtheta
    tip = run.tip + rng.uniform(-1.0, 1.0, run.tip.shape) * noise.tip_noise
    w = open_writer(Path(path), storage)
    try:
        c_ref = w.add_connection(spec.reference_topic, "std_msgs/msg/String", typestore=ts)
        c_js = w.add_connection(spec.joint_states, "sensor_msgs/msg/JointState", typestore=ts)
        c_sg = w.add_connection(spec.strain, "std_msgs/msg/Float64MultiArray", typestore=ts)
        w.write(c_ref, int(t_ns[0]), ts.serialize_cdr(T["std_msgs/msg/String"](data=ref.sha256),
                                                                 "std_msgs/msg/String"))
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        drop = set(int(i) for i in noise.drop)
        for i in range(k):
            ns = int(stamps[i])
            if i not in drop:
                head = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                                       nanosec=ns % 10**9),
                                                frame_id="")
                js = T["sensor_msgs/msg/JointState"](header=head, name=list(ref.joint_names),
                                                     position=np.asarray(theta[i], float),
                                                     velocity=np.asarray(dtheta[i], float),
                                                     effort=np.asarray(run.u[i], float))
                w.write(c_js, ns, ts.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            arrival = int(t_ns[i] + round(noise.latency * 1e9))
            sg = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.asarray(tip[i], float))
            w.write(c_sg, arrival, ts.serialize_cdr(sg, "std_msgs/msg/Float64MultiArray"))
    finally:
        w.close()
    return Path(path)
