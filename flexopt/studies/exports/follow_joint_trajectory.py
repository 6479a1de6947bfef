r"""``follow_joint_trajectory``: a ``control_msgs/action/FollowJointTrajectory`` goal as YAML.

The goal a lab sends to joint_trajectory_controller's ``~/follow_joint_trajectory`` action::

    ros2 action send_goal /joint_trajectory_controller/follow_joint_trajectory \\
        control_msgs/action/FollowJointTrajectory "$(grep -v '^#' plan.goal.yaml)"

``trajectory`` is the ``ros2`` format's JointTrajectory; the tolerances come from the plan
(``metadata["tolerances"]``, computed by :func:`flexopt.studies.export.plan_tolerances`):

* ``path_tolerance``: per joint, the position error allowed during the motion: TOLERANCE_FACTOR x the
  largest tracking error |Theta - Theta_d| of the stored closed loop of this run (its scenario), at least
  the floor; velocity and acceleration 0 (not checked);
* ``goal_tolerance``: per joint, the position error allowed at the end: TOLERANCE_FACTOR x the stored
  run's final joint error, at least the floor; velocity 0 (not checked);
* ``goal_time_tolerance``: the study's residual window (``[simulation] t_after``): the arm has that long
  after t_f to come within the goal tolerance.
"""

from __future__ import annotations

from pathlib import Path

from .base import ExportedReference, FormatError, meta_lines, number_text, parse_meta_lines, register_format
from .ros2_trajectory import trajectory_from_message, trajectory_yaml

__all__ = ["write_follow_joint_trajectory", "read_follow_joint_trajectory", "duration_yaml"]


def duration_yaml(seconds: float) -> str:
    """``{sec: S, nanosec: N}`` of a builtin_interfaces/Duration (rounded to the nanosecond)."""
    sec, nsec = divmod(int(round(float(seconds) * 1e9)), 10**9)
    return f"{{sec: {sec}, nanosec: {nsec}}}"


def _tolerances(ref: ExportedReference, key: str, name: str) -> str:
    lines = [f"{name}:\n"]
    for j, joint in enumerate(ref.joint_names):
        lines.append(f"  - {{name: {joint}, position: {number_text(ref.metadata['tolerances'][key][j])}, "
                     "velocity: 0.0, acceleration: 0.0}\n")
    return "".join(lines)


def read_follow_joint_trajectory(path: Path) -> ExportedReference:
    """The reference of a ``follow_joint_trajectory`` goal."""
    import yaml

    text = Path(path).read_text("utf-8")
    meta = parse_meta_lines([ln for ln in text.splitlines() if ln.startswith("#")])
    goal = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    if not isinstance(goal, dict) or "trajectory" not in goal:
        raise FormatError(f"{path}: not a FollowJointTrajectory goal (no 'trajectory' key)")
    return trajectory_from_message(goal["trajectory"], meta)


@register_format("follow_joint_trajectory", ".goal.yaml", read=read_follow_joint_trajectory)
def write_follow_joint_trajectory(ref: ExportedReference) -> str:
    """ROS 2 ``control_msgs/action/FollowJointTrajectory`` goal YAML: the trajectory and tolerances from the plan."""
    tol = ref.metadata.get("tolerances")
    if not tol:
        raise FormatError("follow_joint_trajectory needs the plan's tolerances (metadata 'tolerances')")
    head = ("# control_msgs/action/FollowJointTrajectory goal written by flexopt export\n"
            + meta_lines({**ref.metadata, "file_format": "follow_joint_trajectory"}))
    body = ("trajectory:\n" + trajectory_yaml(ref, "  ")
            + _tolerances(ref, "path_position_rad", "path_tolerance")
            + _tolerances(ref, "goal_position_rad", "goal_tolerance")
            + f"goal_time_tolerance: {duration_yaml(tol['goal_time_tolerance_s'])}\n")
    return head + body
