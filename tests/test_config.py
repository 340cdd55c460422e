"""Robot configurations load, bind to their models, and bad ones fail clearly."""

from __future__ import annotations

import math
import tomllib

import mujoco
import numpy as np
import pytest

from controller.config import parse_robot_config
from controller.errors import ConfigError
from controller.model import RobotModel
from robots import available, config_path, resolve_robot


def _surena_table() -> dict:
    return tomllib.loads(config_path("surena_mini").read_text())


def _parse(table: dict):
    return parse_robot_config(table, base_dir=config_path("surena_mini").parent)


def test_shipped_robots():
    assert {"surena_mini", "robotis_op3"} <= set(available())


def test_both_robots_bind_to_their_models(any_robot):
    rm = RobotModel(any_robot)
    assert rm.n_joints == len(any_robot.joints)
    assert np.all(rm.q_min <= rm.q_nominal) and np.all(rm.q_nominal <= rm.q_max)
    assert len(rm.sole_geom_ids) >= 2


def test_surena_matches_table_one(surena):
    """Table I: 0.53 m, CoM 0.35 m (+-0.01), 3.6 kg (+-0.05), foot 0.15 x 0.08 m, arms 0.4 kg, 23 DoF."""
    rm = RobotModel(surena)
    m = rm.model
    stand = rm.standing_pose()
    assert abs(rm.total_mass - 3.6) <= 0.05
    assert abs(stand.com_height - 0.35) <= 0.01
    assert m.nu == 23 and len(surena.joints) == 23
    d = mujoco.MjData(m)
    d.qpos[:] = stand.qpos
    mujoco.mj_kinematics(m, d)
    head = m.geom("head")
    top = d.geom_xpos[head.id][2] + head.size[2]
    assert abs(top - 0.53) <= 0.01
    for sole in ("l_sole", "r_sole"):
        assert np.allclose(2 * m.geom(sole).size[:2], [0.15, 0.08])
    for arm in ("l_shoulder_link", "r_shoulder_link"):
        assert m.body_subtreemass[m.body(arm).id] == pytest.approx(0.4, abs=1e-9)
    # IMU site with orientation, gyro and accelerometer sensors.
    types = {int(m.sensor_type[i]) for i in range(m.nsensor) if m.sensor_objid[i] == m.site("imu").id}
    assert {int(mujoco.mjtSensor.mjSENS_FRAMEQUAT), int(mujoco.mjtSensor.mjSENS_GYRO),
            int(mujoco.mjtSensor.mjSENS_ACCELEROMETER)} <= types


def test_signs_agree_with_world_axes(any_robot):
    """sign * (world joint axis) is the same for every joint of a group, on both robots,
    and the same across robots: the configs encode one physical convention."""
    rm = RobotModel(any_robot)
    m = rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_kinematics(m, d)
    expected = {"sagittal.ankle": -1, "sagittal.hip": 1, "sagittal.shoulder": -1, "sagittal.elbow": -1,
                "lateral.ankle": 1, "lateral.hip": -1, "lateral.shoulder": 1}
    for g in any_robot.groups:
        component = 1 if g.plane == "sagittal" else 0  # pitch about y, roll about x
        for j, s in zip(g.joints, g.signs, strict=True):
            axis = d.xaxis[m.joint(j).id]
            assert abs(axis[component]) > 0.9, f"{j} is not a {g.plane} joint"
            assert np.sign(axis[component]) * s == expected[g.key], f"{g.key}: {j}"


def test_model_override_and_missing_model(op3):
    assert op3.model_path.name == "scene.xml"
    with pytest.raises(ConfigError, match="--model"):
        resolve_robot("robotis_op3")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.pop("imu"), "missing key 'imu'"),
        (lambda t: t.update(colour="red"), "unknown key"),
        (lambda t: t["control"].update(period_s=0.011), "whole multiple"),
        (lambda t: t["groups"]["sagittal"]["hip"]["joints"].update(l_hip_pitch=2), "sign must be 1 or -1"),
        (lambda t: t["groups"]["sagittal"]["hip"].update(kp=100.0), "outside"),
        (lambda t: t["groups"]["sagittal"]["hip"]["joints"].update(nope=1), "'nope' is not in joints"),
        (lambda t: t["groups"]["sagittal"].update(knee={}), "unknown key"),
        (lambda t: t["nominal"].update(l_knee=math.inf), "finite"),
        (lambda t: t.update(model="missing.xml"), "model file not found"),
    ],
)
def test_bad_config_is_refused_with_a_clear_message(edit, message):
    table = _surena_table()
    edit(table)
    with pytest.raises(ConfigError, match=message):
        _parse(table)


def test_config_naming_a_joint_the_model_lacks(tmp_path):
    table = _surena_table()
    table["joints"] = [*table["joints"], "tail"]
    config = _parse(table)
    with pytest.raises(ConfigError, match="no joint named 'tail'"):
        RobotModel(config)
