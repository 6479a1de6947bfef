"""The arm model layer: links and actuators, clamped modes, the recursive equations of motion and ArmModel
(paper Sec. 2); the symbolic Lagrangian survives as the tests' oracle."""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".dynamics": ("ArmModel", "Energy", "Partition"),
    ".links": ("PRESETS", "Actuator", "Arm", "Link", "preset", "table1", "table1_vertical", "three_link"),
    ".modes": ("ModeShapes", "clamped_modes", "modes_for_link"),
})

if TYPE_CHECKING:
    from .dynamics import ArmModel, Energy, Partition
    from .links import PRESETS, Actuator, Arm, Link, preset, table1, table1_vertical, three_link
    from .modes import ModeShapes, clamped_modes, modes_for_link

__all__ = ["Actuator", "Arm", "ArmModel", "Energy", "Link", "ModeShapes", "PRESETS", "Partition",
           "clamped_modes", "modes_for_link", "preset", "table1", "table1_vertical", "three_link"]
