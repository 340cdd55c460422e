"""Shared fixtures: the two robots (the OP3 model is loaded from ../shared, never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from robots import resolve_robot

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PUSHLAB_SHARED", REPO.parent / "shared"))
OP3_MODEL = SHARED / "robots" / "robotis_op3" / "scene.xml"


def robot_config(name: str):
    if name == "robotis_op3":
        if not OP3_MODEL.is_file():
            pytest.skip(f"OP3 model not found at {OP3_MODEL} (set PUSHLAB_SHARED)")
        return resolve_robot(name, model=OP3_MODEL)
    return resolve_robot(name)


@pytest.fixture(scope="session")
def surena():
    return robot_config("surena_mini")


@pytest.fixture(scope="session")
def op3():
    return robot_config("robotis_op3")


@pytest.fixture(scope="session", params=["surena_mini", "robotis_op3"])
def any_robot(request):
    return robot_config(request.param)
