"""Robot configuration: the validated contents of a robot's ``robot.toml``.

:func:`load_robot_config` reads and checks a file; :class:`RobotConfig` is what the
controller, the backends and the server take. The ``[stepping]`` table is
:class:`SteppingConfig` (:mod:`controller.config.stepping`).
"""

from controller.config.robot import (
    ALL_STRATEGIES,
    GROUPS_BY_PLANE,
    PLANES,
    STEP,
    STRATEGIES,
    STRATEGY_OF_GROUP,
    JointGroup,
    RobotConfig,
    load_robot_config,
    parse_robot_config,
)
from controller.config.stepping import KEYFRAME_BOUNDS, KEYFRAME_COLUMNS, SteppingConfig, overlay_stepping

__all__ = [
    "ALL_STRATEGIES", "GROUPS_BY_PLANE", "KEYFRAME_BOUNDS", "KEYFRAME_COLUMNS", "PLANES", "STEP", "STRATEGIES",
    "STRATEGY_OF_GROUP", "JointGroup", "RobotConfig", "SteppingConfig", "load_robot_config", "overlay_stepping",
    "parse_robot_config",
]
