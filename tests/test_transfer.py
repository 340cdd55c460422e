"""``pushlab transfer`` on the virtual robot: the push rig on its bus, one push grid on the wire
and in the simulations, outcome agreement reported."""

from __future__ import annotations

import json
import random
import subprocess
import sys

import pytest
from support import REPO, start_virtual_robot, stop_virtual_robot

pytest.importorskip("dynamixel_sdk")


def _transfer(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", "transfer", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def test_transfer_refuses_to_push_without_arm():
    out = _transfer("--port", "/dev/null", timeout=60)
    assert out.returncode == 2 and "--arm" in out.stderr


def test_a_grid_that_is_not_a_reports_is_refused_before_the_bus_is_opened(tmp_path):
    """``--grid`` takes the pushes of an earlier report; anything else is refused, naming the
    flag, before the port (here one that does not exist) is touched."""
    (tmp_path / "none.json").write_text(json.dumps({"wire": []}))
    (tmp_path / "zero.json").write_text(json.dumps({"grid": [{"direction_deg": 0, "impulse_Ns": 0, "duration_s": 0.1}]}))
    for name, why in (("none.json", "grid"), ("zero.json", "impulse_Ns > 0"), ("missing.json", "No such file")):
        out = _transfer("--port", "/dev/no_such_bus", "--arm", "--grid", str(tmp_path / name), timeout=60)
        assert out.returncode == 2, out.stderr
        assert "--grid" in out.stderr and why in out.stderr and "no_such_bus" not in out.stderr, out.stderr


def test_the_push_rig_pushes_and_stands_the_virtual_robot_up(surena):
    """The rig's registers over the real SDK: a push moves the robot, a stand-up puts it back
    and holds it until the servos are armed again."""
    import math

    from backends.base import PushRequest
    from backends.dynamixel.backend import DynamixelBackend
    from backends.dynamixel.config import dynamixel_config
    from backends.dynamixel.push_rig import PushRig
    from backends.dynamixel.virtual import VirtualRobot
    from controller.types import Command

    robot = VirtualRobot(surena)
    robot.start()
    b = DynamixelBackend(surena, dynamixel_config(surena, port=robot.device))
    try:
        b.reset()
        rig = PushRig.find(b)
        assert rig is not None
        b.arm()
        goal = Command(surena.nominal_vector())

        def hold(seconds: float) -> None:
            """The host holding the goal for ``seconds`` of the robot's own (simulated) time: a
            count of host ticks once saw 0.18 s of it go by in a loaded suite, the robot still
            tipping over."""
            until = robot.ground_truth().time + seconds
            for _ in range(3000):
                if robot.ground_truth().time >= until:
                    return
                b.step(goal)

        rig.push(PushRequest(impulse=3.0, duration=0.1, direction_deg=0.0))  # far past the limit: it falls
        hold(1.5)
        fallen = robot.ground_truth()
        assert fallen.tilt > math.radians(20), math.degrees(fallen.tilt)
        b.disarm()
        rig.stand_up()
        held = robot.ground_truth()
        assert held.tilt < math.radians(1) and not held.fallen
        b.arm()
        hold(1.0)
        standing = robot.ground_truth()
        assert standing.tilt < math.radians(3) and not standing.fallen
    finally:
        b.close()
        robot.stop()


@pytest.mark.slow
def test_transfer_runs_the_grid_on_the_wire_and_in_the_simulations(tmp_path):
    """20 pushes (5 impulses around the envelope x 4 directions) on the virtual robot with a random
    hidden plant, compared with the simulation on that plant (identification done perfectly)
    and with the nominal simulation: every push reaches the robot and is scored, and the report
    adds up."""
    seed = random.Random().randrange(10_000)
    print("hidden plant: random:", seed)
    proc, device = start_virtual_robot("--plant", f"random:{seed}")
    try:
        out = _transfer("--port", device, "--arm", "--plant", f"random:{seed}", "--json",
                        "-o", str(tmp_path / "transfer.json"))
    finally:
        stop_virtual_robot(proc)
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout)
    assert report == json.loads((tmp_path / "transfer.json").read_text())
    wire = report["wire"]
    assert len(wire) == 20 and {w["direction_deg"] for w in wire} == {0.0, 90.0, 180.0, 270.0}
    # The grid asked for, in the report for --grid to push again (the rig delivers what is asked).
    assert [(g["direction_deg"], g["impulse_Ns"]) for g in report["grid"]] == \
        [(w["direction_deg"], pytest.approx(w["impulse_Ns"], abs=1e-3)) for w in wire]
    print(json.dumps({k: {a: v for a, v in s.items() if a != "outcomes"} for k, s in report["simulations"].items()}))
    print("wire:", [(w["direction_deg"], w["impulse_Ns"], w["recovered"]) for w in wire])
    # Every push reached the robot: transfer reads the rig's count of pushes after each and fails
    # when it did not grow (the return code above). The estimated CP's peak is no proof: a
    # 0.21 N*s push sideways moved it 2 mm on random:9021 (0.21 of the LIPM's jump), and the
    # default gains' limit cycle alone reaches centimetres.
    for name in ("identified", "nominal"):
        sim = report["simulations"][name]
        assert sim["pushes"] == 20 and len(sim["outcomes"]) == 20
        # The agreement is what the two outcome lists say.
        same = sum(w["recovered"] == o["recovered"] for w, o in zip(wire, sim["outcomes"], strict=True))
        assert sim["agreed"] == same and sim["agreement"] == pytest.approx(same / 20)
        assert sim["cp_trace_rms_error_m"] is None or 0 < sim["cp_trace_rms_error_m"] < 0.05
    # How well a simulation predicts the wire is the figure this command measures, not a
    # property the test may assume: 0.45-0.95 on five plants (docs/hardware.md); on random:6116
    # the wire recovered 4 of 20, the simulation on its plant 13.
    print("agreement, identified and nominal:", report["simulations"]["identified"]["agreement"],
          report["simulations"]["nominal"]["agreement"])


def test_a_strategy_set_the_envelope_does_not_run_is_refused_before_the_bus_is_opened():
    """``--strategies`` sizes the grid by that set's envelope: an unknown name, or a set the
    envelope has no row for, is refused naming the flag, and the port is never touched."""
    for text, why in (("ankle,fly", "unknown strategy fly"), ("ankle,step", "sized by an envelope")):
        out = _transfer("--port", "/dev/no_such_bus", "--arm", "--strategies", text, timeout=60)
        assert out.returncode == 2, out.stderr
        assert "--strategies" in out.stderr and why in out.stderr and "no_such_bus" not in out.stderr, out.stderr


def test_the_step_runs_on_the_wire_as_in_the_simulation(tmp_path):
    """The stepping strategy on the virtual robot, through dynamixel-sdk and the push rig: a push
    well past what ankle, hip and arms stand there (1.7 N*s forward over 0.1 s with
    ``gains-hardware.toml``, measured 2026-12-24) makes the robot step on the wire and in the
    simulation, a soft one does not in either, and the report counts the steps. Whether the
    stepped push then stands is what the command measures, not what the test assumes
    (docs/results/stepping.md, "On the wire")."""
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"grid": [{"direction_deg": 0.0, "impulse_Ns": 1.0, "duration_s": 0.1},
                                         {"direction_deg": 0.0, "impulse_Ns": 2.3, "duration_s": 0.1}]}))
    proc, device = start_virtual_robot()
    try:
        out = _transfer("--port", device, "--arm", "--grid", str(grid), "--strategies", "ankle,hip,arm,step",
                        "--gains", str(REPO / "robots/surena_mini/gains-hardware.toml"), "--json", timeout=300)
    finally:
        stop_virtual_robot(proc)
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout)
    assert report["strategies"] == "ankle+hip+arm+step"
    soft, hard = report["wire"]
    print("wire:", soft, hard)
    # The soft push stepped in one clean suite run of four (2026-12-24) and in 2 of 13 runs beside
    # two CPU hogs (CP error 10 and 41 cm, against 2.2 cm): transfer's loop ran at the priority
    # of any work, late ticks rocked the robot. At the control loop's priority: 16 of 16 under
    # the same load took no step, CP error 2.1-2.8 cm.
    assert soft["steps"] == 0 and soft["recovered"], soft
    assert hard["steps"] >= 1, hard
    sim_soft, sim_hard = report["simulations"]["nominal"]["outcomes"]
    assert sim_soft["steps"] == 0 and sim_hard["steps"] >= 1, (sim_soft, sim_hard)
