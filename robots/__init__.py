"""Robot descriptions shipped with pushlab: one folder per robot with ``robot.toml``.

``surena_mini`` ships its MJCF. ``robotis_op3`` ships only its configuration; its
model is given at run time with ``--model``.
"""

from __future__ import annotations

from pathlib import Path

from controller.config import RobotConfig, load_robot_config
from controller.errors import ConfigError

ROBOTS_DIR = Path(__file__).resolve().parent
DEFAULT_ROBOT = "surena_mini"


def available() -> list[str]:
    """Names of the robots shipped with pushlab."""
    return sorted(p.parent.name for p in ROBOTS_DIR.glob("*/robot.toml"))


def config_path(name: str) -> Path:
    path = ROBOTS_DIR / name / "robot.toml"
    if not path.is_file():
        raise ConfigError(f"unknown robot {name!r}; shipped robots: {', '.join(available())}")
    return path


def resolve_robot(robot: str | None = None, *, model: str | Path | None = None,
                  robot_config: str | Path | None = None, stepping: str | Path | None = None) -> RobotConfig:
    """The robot a command line names: ``--robot NAME`` or ``--robot-config PATH``,
    each optionally with ``--model PATH`` replacing the model file and ``--stepping FILE``
    stepping values over its own."""
    if robot_config is not None:
        return load_robot_config(robot_config, model=model, stepping=stepping)
    return load_robot_config(config_path(robot or DEFAULT_ROBOT), model=model, stepping=stepping)
