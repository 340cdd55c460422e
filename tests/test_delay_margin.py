"""Gains without a delay margin are named before they meet a bus: the robot unpushed in the
simulation with 6 ms of command latency (``app.lab.delay_margin``), as ``pushlab robot check``
and ``pushlab serve --backend dynamixel`` run it.

Measured 2026-12-24 (CP error std at 4 / 6 / 10 ms): surena_mini's defaults 0.5 / 6.95 / 10.6 mm,
its gains-hardware.toml 0.0 at all three, the OP3's defaults 0.02 mm; the check's line is 3 mm.
"""

from __future__ import annotations

from support import REPO

from app.cli.args import load_gains_file
from app.lab.delay_margin import STILL_M, delay_check


def test_the_defaults_tuned_without_latency_swing_and_the_hardware_gains_stand(surena):
    swinging = delay_check(surena)
    assert not swinging.still, swinging  # 6.95 mm against the 3 mm line
    # The arms, as on the wire: 1.54 rad, the next group (the hips) 0.27.
    assert swinging.group == "sagittal.shoulder" and swinging.output_std > 0.5
    assert "limit cycle" in swinging.message() and "gains-hardware.toml" in swinging.message()
    hardware = delay_check(surena, load_gains_file(surena, str(REPO / "robots/surena_mini/gains-hardware.toml")))
    assert hardware.still and hardware.cp_std_m < 0.3 * STILL_M, hardware
    assert "stand still" in hardware.message()
    # Without latency the defaults stand: the check is about the bus, not the gains alone.
    assert delay_check(surena, latency_s=0.0).cp_std_m < 0.3 * STILL_M


def test_the_op3s_defaults_stand_with_the_latency(op3):
    assert delay_check(op3).cp_std_m < 0.3 * STILL_M
