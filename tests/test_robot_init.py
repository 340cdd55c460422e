"""A robot nobody configured: ``pushlab robot init`` drafts its configuration from the model,
``pushlab robot check`` says whether it balances, and the model-reading errors say what to fix."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import warnings

import numpy as np
import pytest

from app.lab.metrics import score_recovery
from app.lab.pushtest import PushTestSpec, run_push_test
from app.lab.robot_check import check_robot
from app.lab.robot_init import draft_config
from backends.base import PushRequest
from controller.config import load_robot_config
from controller.errors import ConfigError
from controller.limits import capture_limits
from controller.model import RobotModel
from robots import resolve_robot
from tests.conftest import REPO, SHARED, robot_config

G1_MODEL = SHARED / "robots" / "unitree_g1" / "scene.xml"
SURENA_MODEL = REPO / "robots" / "surena_mini" / "scene.xml"


def _g1():
    if not G1_MODEL.is_file():
        pytest.skip(f"G1 model not found at {G1_MODEL} (set PUSHLAB_SHARED)")
    return G1_MODEL


@pytest.mark.parametrize("name", ["surena_mini", "robotis_op3"])
def test_init_finds_the_hand_written_groups_signs_feet_and_joints(name, tmp_path):
    hand = robot_config(name)
    draft = draft_config(hand.model_path, tmp_path / "robot.toml", try_gains=False)
    (tmp_path / "robot.toml").write_text(draft.text)
    assert draft.groups == {g.key: dict(zip(g.joints, (int(s) for s in g.signs), strict=True)) for g in hand.groups}
    drafted = load_robot_config(tmp_path / "robot.toml")
    assert set(drafted.joints) == set(hand.joints)
    assert drafted.foot_bodies == hand.foot_bodies
    # The OP3 has no keyframe: its arms, straight out at the zero pose, are lowered most of the
    # way to hanging, as the hand-written nominal pose has them (1.3 rad).
    for joint, angle in hand.nominal.items():
        if "sho_roll" in joint:
            assert abs(drafted.nominal[joint] - angle) < 0.15


def test_init_writes_a_file_that_reads_back_with_its_reasons(tmp_path):
    draft = draft_config(SURENA_MODEL, tmp_path / "robot.toml", try_gains=False)
    (tmp_path / "robot.toml").write_text(draft.text)
    data = tomllib.loads(draft.text)
    assert (tmp_path / data["model"]).resolve() == SURENA_MODEL
    assert "# left leg knee pitch" in draft.text and "# signs:" in draft.text and "# model: kp =" in draft.text
    config = load_robot_config(tmp_path / "robot.toml")
    assert config.push_body == "torso" and config.imu_site == "imu"
    for g in config.groups:
        assert 0 < g.kp_default < g.kp_max


@pytest.mark.slow
def test_the_g1_drafted_from_its_model_alone_passes_the_check_unedited(tmp_path):
    draft = draft_config(_g1(), tmp_path / "robot.toml", try_gains=False)
    (tmp_path / "robot.toml").write_text(draft.text)
    config = load_robot_config(tmp_path / "robot.toml")
    assert set(draft.groups) == {"sagittal.ankle", "sagittal.hip", "sagittal.shoulder", "sagittal.elbow",
                                 "lateral.ankle", "lateral.hip", "lateral.shoulder"}
    assert config.foot_bodies == ("left_ankle_roll_link", "right_ankle_roll_link")
    assert config.nominal["left_elbow_joint"] == pytest.approx(1.28)  # from the 'stand' keyframe
    assert any("6.0 rad/s assumed" in w for w in draft.warnings)  # the model gives no joint speed
    report = check_robot(config, stand_s=4.0)
    assert report.passed, report.lines()
    stood = [m for level, m in report.findings if m.startswith("stands")]
    assert len(stood) == 2
    # Pushed at its torso, 1.47 times its CoM's height: the check says how much of the LIPM's
    # limits a stiff body takes there (docs/results/push-height.md: 0.73-0.74).
    [pushed] = [m for level, m in report.findings if m.startswith("pushed")]
    shares = [float(x.split()[-1]) for x in pushed.split(": ")[-1].split(" (")[0].split(", ")]
    assert len(shares) == 4 and all(0.6 < x < 0.85 for x in shares), pushed


def test_the_g1_steps_as_its_model_allows_without_a_stepping_table(tmp_path):
    """A robot nobody configured a step for: its legs are found on the path from the pelvis to
    each foot, and its reach and swing come from its kinematics and servos (a 1.3 m robot
    reaches further than a kid-size one, and a step raises its limits forward and back)."""
    from controller.stepping.reach import leg_chains, step_capability

    draft = draft_config(_g1(), tmp_path / "robot.toml", try_gains=False)
    (tmp_path / "robot.toml").write_text(draft.text)
    config = load_robot_config(tmp_path / "robot.toml")
    assert config.stepping is None
    rm = RobotModel(config)
    legs = leg_chains(rm)
    assert [leg[3] for leg in legs] == ["left_knee_joint", "right_knee_joint"]
    assert all(len(leg) == 6 and leg[0].endswith("hip_pitch_joint") for leg in legs)
    step = step_capability(config, rm)
    assert 0.4 < step.leg_length_m < 0.7 and 0.3 < step.reach_m("forward") < 1.0
    lim = capture_limits(config, rm, step=step, duration_s=0.1)
    for d in lim.directions:
        assert d.one_step_Ns >= d.ankle_hip_arm_Ns
    assert lim.directions[0].one_step_Ns > 1.5 * lim.directions[0].ankle_hip_arm_Ns


def test_check_fails_on_backwards_ankles_and_says_so(tmp_path):
    draft = draft_config(SURENA_MODEL, tmp_path / "robot.toml", try_gains=False)
    text = draft.text.replace("joints = { l_ankle_pitch = -1, r_ankle_pitch = -1 }",
                              "joints = { l_ankle_pitch = 1, r_ankle_pitch = 1 }")
    assert text != draft.text
    (tmp_path / "robot.toml").write_text(text)
    report = check_robot(load_robot_config(tmp_path / "robot.toml"), stand_s=2.0)
    assert not report.passed
    assert any(level == "FAIL" and "sagittal.ankle" in m and "BACKWARDS" in m for level, m in report.findings)


def test_cli_init_refuses_to_overwrite_and_writes_with_quick(tmp_path):
    out = tmp_path / "robot.toml"
    out.write_text("keep me")
    run = [sys.executable, "-m", "app.cli", "robot", "init", str(SURENA_MODEL), "-o", str(out), "--quick"]
    refused = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "--force" in refused.stderr and out.read_text() == "keep me"
    done = subprocess.run([*run, "--force"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "sagittal.ankle" in done.stdout and "next: pushlab robot check" in done.stdout
    assert load_robot_config(out).name == "surena_mini"


def test_a_robot_file_without_a_floor_gets_one_and_a_warning():
    config = resolve_robot(None, model=REPO / "robots" / "surena_mini" / "surena_mini.xml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run_push_test(config, PushTestSpec(push=PushRequest(impulse=0.3, duration=0.1), seconds=2.0))
    assert any("has no floor" in str(w.message) for w in caught)
    assert result.recovered and result.reason is None


def test_an_unrecovered_push_says_why(surena):
    fell = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=4.0, duration=0.1), seconds=2.0))
    assert not fell.recovered and fell.reason and fell.reason.startswith("fell at")
    # The other two reasons, from the scoring itself on made-up runs (a chaotic sway is no
    # place to pin "not settled yet" or "slid 11 mm").
    t = np.arange(0.0, 2.0, 0.01)
    polygon = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    common = {"t": t, "cp_ref": np.zeros(2), "tilt": np.zeros_like(t), "fallen": np.zeros(len(t), dtype=bool),
              "onset_s": 0.5, "polygon": polygon, "settle_radius_m": 0.02, "feet_tolerance_m": 0.01}
    swaying = np.stack([0.05 * np.cos(3 * t), np.zeros_like(t)], axis=1)  # never within 20 mm for good
    unsettled = score_recovery(cp=swaying, feet_displacement_m=0.0, **common)
    assert not unsettled.recovered and "did not settle within 20 mm" in (unsettled.reason or "")
    slid = score_recovery(cp=np.zeros((len(t), 2)), feet_displacement_m=0.05, **common)
    assert not slid.recovered and (slid.reason or "").startswith("a foot moved 50 mm")
    still = score_recovery(cp=np.zeros((len(t), 2)), feet_displacement_m=0.0, **common)
    assert still.recovered and still.reason is None


def test_limits_read_the_joints_actuatorfrcrange(tmp_path):
    draft = draft_config(_g1(), tmp_path / "robot.toml", try_gains=False)
    (tmp_path / "robot.toml").write_text(draft.text)
    lim = capture_limits(load_robot_config(tmp_path / "robot.toml"))
    hip = lim.hip["sagittal.hip"]
    assert hip.tau_source == "joint actuatorfrcrange" and hip.tau_max == pytest.approx(2 * 88.0)
    assert "rate_limit" in hip.omega_source  # undamped joints: the configured rate limit, said so


def test_a_name_the_model_lacks_is_reported_with_the_key_and_the_nearest_names(tmp_path):
    text = (REPO / "robots" / "surena_mini" / "robot.toml").read_text()
    text = text.replace('bodies = ["l_foot", "r_foot"]', 'bodies = ["l_foot_link", "r_foot"]')
    text = text.replace('model = "scene.xml"', f'model = "{SURENA_MODEL}"')
    (tmp_path / "robot.toml").write_text(text)
    config = load_robot_config(tmp_path / "robot.toml")
    with pytest.raises(ConfigError) as err:
        RobotModel(config)
    message = str(err.value)
    assert str(tmp_path / "robot.toml") in message and "feet.bodies" in message
    assert "'l_foot_link'" in message and "nearest: l_foot" in message


@pytest.mark.slow
def test_the_first_gains_it_writes_recover_no_less_than_the_passive_robot(tmp_path):
    """surena_mini from its model alone: the gains robot init writes, tried on the model, recover
    at least what the passive robot does in each direction (here far more: 1.78 against 1.23 N*s
    forward), and the tries are in the file."""
    draft = draft_config(SURENA_MODEL, tmp_path / "robot.toml", workers=2)
    assert [c.plane for c in draft.choices] == ["sagittal", "lateral"]
    final = draft.choices[-1]
    for d, passive in final.passive_Ns.items():
        assert final.chosen_Ns[d] >= passive - 0.02, (d, final.chosen_Ns, final.passive_Ns)
    assert final.chosen_Ns[0.0] > 1.2 * final.passive_Ns[0.0]
    assert "<- written below" in draft.text and "passive (controller off)" in draft.text
