"""The arm model layer: links, clamped modes, the symbolic Lagrangian and ArmModel (paper Sec. 2)."""

from .dynamics import ArmModel, Energy, Partition
from .links import PRESETS, Arm, Link, preset, table1
from .modes import ModeShapes, clamped_modes, modes_for_link

__all__ = ["Arm", "ArmModel", "Energy", "Link", "ModeShapes", "PRESETS", "Partition",
           "clamped_modes", "modes_for_link", "preset", "table1"]
