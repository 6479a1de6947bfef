"""The files ``flexopt export`` writes: one module per format, each registered once (see :mod:`.base`).

=========================  ==============  ===================================================
format                     suffix          module
=========================  ==============  ===================================================
``csv``                    .csv            :mod:`.csv_table` (units in the column names; metadata
                                           in ``<file>.meta.json``)
``json``                   .json           :mod:`.json_arrays`
``ros2``                   .yaml           :mod:`.ros2_trajectory` (trajectory_msgs/JointTrajectory)
``follow_joint_trajectory`` .goal.yaml     :mod:`.follow_joint_trajectory` (the action goal with
                                           tolerances from the plan)
``jtc_config``             .jtc.yaml       :mod:`.jtc_config` (joint_trajectory_controller parameters)
``rosbag2``                .bag            :mod:`.rosbag2` (sqlite3 storage; ``rosbag2_mcap``: mcap)
=========================  ==============  ===================================================

Units: s, rad, rad/s, rad/s^2, N m (effort = the Eq. (10) feedforward u_ff), m (tip deflection
w_i(L_i)), N m/rad (Kp), N m s/rad (Kd).  Numbers are written with Python's shortest round-trip
representation, so a file read back gives the exported samples exactly (the ROS files' times are
integer nanoseconds).  A new format is one module with one :func:`register_format`, imported here.
"""

from .base import (EXPORT_FORMATS, FIELDS, SAMPLED_FIELDS, UNITS, ExportedReference, ExportFormat, FormatError,
                   read_export, reference_sha256, register_format, write_export)
from . import csv_table, json_arrays, ros2_trajectory, follow_joint_trajectory, jtc_config, rosbag2  # noqa: E402,F401

__all__ = ["EXPORT_FORMATS", "FIELDS", "SAMPLED_FIELDS", "UNITS", "ExportedReference", "ExportFormat", "FormatError",
           "read_export", "reference_sha256", "register_format", "write_export"]
