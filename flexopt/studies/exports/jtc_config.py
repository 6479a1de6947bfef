"""``jtc_config``: a joint_trajectory_controller parameter file for the exported run (ros2_control).

Targets **ros2_controllers 4.x (ROS 2 Jazzy)**: the parameter names of its generated parameter library
(``joints``, ``command_interfaces``, ``state_interfaces``, ``gains.<joint>.p/i/d/i_clamp/ff_velocity_scale``,
``constraints.<joint>.trajectory/goal``, ``constraints.goal_time``, ``constraints.stopped_velocity_tolerance``,
``allow_nonzero_velocity_at_trajectory_end``, ``interpolation_method``) and the controller manager's
``update_rate`` (an integer, Hz: the export's rate).  Loaded with::

    ros2 run controller_manager spawner joint_trajectory_controller --param-file plan.jtc.yaml

What it declares: the joints of the export; ``command_interfaces: [effort]`` and ``state_interfaces:
[position, velocity]`` (the gains act only on an effort or velocity command interface); the run's
Eq. (13) gains as ``gains.<joint>.p`` = Kp and ``.d`` = Kd (N m/rad, N m s/rad; i = 0); the path and goal
position tolerances of :mod:`.follow_joint_trajectory`.  A scheduled gain k(t) has no constant
equivalent: the writer refuses it (export the gains with ``csv`` or ``json``).

Stock joint_trajectory_controller on an effort interface commands
``u = p e + d e' + ff_velocity_scale Theta_d'`` from the interpolated trajectory: it does not add a
point's ``effort`` as feedforward.  The Eq. (10) u_ff needs a controller that adds it (or a
``position, effort`` hardware whose drive closes the position loop); the header says so.
"""

from __future__ import annotations

import math

import numpy as np

from .base import ExportedReference, FormatError, meta_lines, number_text, register_format

__all__ = ["write_jtc_config", "TARGET", "CONTROLLER_NAME"]

TARGET = "ros2_controllers 4.x (ROS 2 Jazzy) joint_trajectory_controller/JointTrajectoryController"
"""The controller release whose parameter names the file uses."""
CONTROLLER_NAME = "joint_trajectory_controller"
"""The controller's node name in the file."""


def _constant(a: np.ndarray | None, what: str) -> np.ndarray:
    if a is None:
        raise FormatError(f"jtc_config needs the run's gains ({what}); this reference carries none")
    a = np.asarray(a, float)
    if not np.allclose(a, a[0], rtol=1e-12, atol=0.0):
        raise FormatError(f"jtc_config: the run's {what} varies in time (a scheduled gain); "
                          "joint_trajectory_controller's gains are constant: export the gains with csv or json")
    return a[0]


@register_format("jtc_config", ".jtc.yaml", read=None)
def write_jtc_config(ref: ExportedReference) -> str:
    """ros2_control joint_trajectory_controller parameters (Jazzy): joints, interfaces, gains.<joint>.p/d, rate."""
    Kp, Kd = _constant(ref.Kp, "Kp"), _constant(ref.Kd, "Kd")
    rate = ref.rate
    if not math.isclose(rate, round(rate), rel_tol=0, abs_tol=1e-9):
        raise FormatError(f"jtc_config: the controller manager's update_rate is an integer (Hz); the export is "
                          f"at {rate:g} Hz (use --rate with a whole number)")
    tol = ref.metadata.get("tolerances") or {}
    if not tol:
        raise FormatError("jtc_config needs the plan's tolerances (metadata 'tolerances')")
    names = ref.joint_names
    lines = [f"# {CONTROLLER_NAME} parameters written by flexopt export; targets {TARGET}\n",
             "# gains: the run's Eq. (13) Kp (p, N m/rad) and Kd (d, N m s/rad) on the effort command interface.\n",
             "# Stock joint_trajectory_controller does not add a point's effort (the Eq. (10) feedforward u_ff)\n",
             "# to its command: send u_ff with a controller that does (see docs/lab.md).\n",
             meta_lines({**ref.metadata, "file_format": "jtc_config", "target": TARGET}),
             "controller_manager:\n  ros__parameters:\n",
             f"    update_rate: {int(round(rate))}  # Hz\n",
             f"    {CONTROLLER_NAME}:\n      type: joint_trajectory_controller/JointTrajectoryController\n",
             "    joint_state_broadcaster:\n      type: joint_state_broadcaster/JointStateBroadcaster\n",
             f"{CONTROLLER_NAME}:\n  ros__parameters:\n",
             "    joints: [" + ", ".join(names) + "]\n",
             "    command_interfaces: [effort]\n",
             "    state_interfaces: [position, velocity]\n",
             "    interpolation_method: splines\n",
             "    allow_nonzero_velocity_at_trajectory_end: false\n",
             "    gains:\n"]
    for j, nm in enumerate(names):
        lines.append(f"      {nm}: {{p: {number_text(Kp[j])}, i: 0.0, d: {number_text(Kd[j])}, i_clamp: 0.0, "
                     "ff_velocity_scale: 0.0}\n")
    lines.append("    constraints:\n")
    lines.append(f"      goal_time: {number_text(tol['goal_time_tolerance_s'])}\n")
    lines.append(f"      stopped_velocity_tolerance: {number_text(tol['stopped_velocity_rad_s'])}\n")
    for j, nm in enumerate(names):
        lines.append(f"      {nm}: {{trajectory: {number_text(tol['path_position_rad'][j])}, "
                     f"goal: {number_text(tol['goal_position_rad'][j])}}}\n")
    return "".join(lines)
