"""``pushlab robot calibrate``: the direction checks, the IMU's mount, the legs' zero offsets and
the arms' and head's on the bus (:mod:`app.lab.calibrate`, :mod:`app.lab.calibrate_zero`,
:mod:`app.lab.calibrate_limbs`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from app.cli.args import comma_list, plant_from_args, robot_from_args
from app.lab.calibrate import (
    calibrate_directions,
    calibrate_imu,
    relocate_model,
    rewrite_directions,
    rewrite_imu_mount,
    rewrite_offsets,
)
from app.lab.calibrate_limbs import calibrate_limbs
from app.lab.calibrate_zero import calibrate_zero
from app.lab.identify import Excitation, Experimenter, IdentifyError
from app.lab.replay import Replay
from app.server.timing import loop_priority
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from backends.plant import nominal_plant
from controller.errors import UsageError
from controller.model import RobotModel


def robot_calibrate(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    if not args.arm:
        raise UsageError("calibrate moves the robot: stand it on its feet, free to move, with a hand near it, "
                         "and pass --arm (a fall or a servo at its torque limit turns the torque off)")
    joints = comma_list(args.joints, config.joints, "--joints", "joint")
    if args.output and config.config_path is None:
        raise UsageError("-o: this robot has no configuration file to rewrite")
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
    backend = DynamixelBackend(config, dynamixel_config(config, port=args.port))
    try:
        with loop_priority():
            backend.reset()
            backend.arm()
            rm = RobotModel(config)
            plant = plant_from_args(args, config)
            ex = Experimenter(backend, config, rm, Excitation(), log=log)
            checks = calibrate_directions(ex, config, joints, log=log)
            flipped = [c.joint for c in checks if c.verdict == "reversed"]
            imu = None if args.no_imu else calibrate_imu(ex, config, log=log, plant=plant, reversed_joints=flipped)
            mount_rad = imu.tilt_rad if imu is not None and imu.tilt_determined else (0.0, 0.0)
            zero, zero_failed, limb = None, None, None
            try:  # a fall here leaves the directions and the mount found standing
                if not args.no_zero:
                    zero = calibrate_zero(ex, config, mount_rad=mount_rad, reversed_joints=flipped, plant=plant, log=log)
                if not args.no_limbs:  # each swing simulated first (a hand into the torso)
                    ex.dry_run = Replay(config, plant or nominal_plant(config, rm.model)).dry_run
                    backend.set_read_current(True)  # their torques (and a servo held near its limit stops it)
                    limb = calibrate_limbs(ex, config, mount_rad=mount_rad, reversed_joints=flipped, log=log)
            except IdentifyError as exc:
                zero_failed = str(exc)
                print(f"pushlab robot calibrate: the zero offsets were not measured: {exc}", file=sys.stderr)
    except IdentifyError as exc:
        print(f"pushlab robot calibrate: {exc}", file=sys.stderr)
        return 1
    finally:
        backend.close()  # torque off
    reversed_joints = [c.joint for c in checks if c.verdict == "reversed"]
    result: dict[str, Any] = {"robot": config.name, "joints": [c.to_dict() for c in checks], "reversed": reversed_joints,
              "undetermined": [c.joint for c in checks if c.verdict in ("undetermined", "not moved")],
              "changed": []}
    if zero is not None:
        result["zero_offsets"] = zero.to_dict()
    if limb is not None:
        result["limb_offsets"] = limb.to_dict()
    if zero_failed is not None:
        result["zero_offsets" if zero is None else "limb_offsets"] = {"error": zero_failed}
    mount = None
    if imu is not None:
        # The readings were turned back by the configuration's mount already: what is found is the rest.
        before = backend.dx.imu.mount_rad if backend.dx.imu is not None else (0.0, 0.0)
        mount = (before[0] + imu.tilt_rad[0], before[1] + imu.tilt_rad[1])
        result["imu"] = {"tilt_found_rad": [round(v, 6) for v in imu.tilt_rad], "mount_rad": [round(v, 6) for v in mount],
                         "sigma_rad": round(float(imu.sigma[:2].max()), 6), "determined": imu.tilt_determined,
                         "experiments": imu.experiments}
    if args.output:  # written even with nothing to change: the next commands name it
        assert config.config_path is not None
        source = Path(config.config_path)
        text, changed = rewrite_directions(source.read_text(), reversed_joints)
        if mount is not None and imu is not None and imu.tilt_determined:
            text, more = rewrite_imu_mount(text, mount)
            changed += more
        offsets = {**(zero.offsets_rad if zero is not None else {}), **(limb.offsets_rad if limb is not None else {})}
        if offsets:
            text, more = rewrite_offsets(text, offsets)
            changed += more
        Path(args.output).write_text(relocate_model(text, source.parent, Path(args.output).parent))
        result["changed"] = changed
        result["written"] = args.output
    rc = 1 if zero_failed is not None else 0  # what was found is written; the run says it fell short
    if args.json:
        print(json.dumps(result, indent=2))
        return rc
    print(f"\n{config.name}: {len(reversed_joints)} reversed: {', '.join(reversed_joints) or 'none'}; "
          f"undetermined: {', '.join(result['undetermined']) or 'none'}")
    if imu is not None:
        print("IMU board turned by roll {:+.2f}, pitch {:+.2f} deg (sd {:.2f})".format(
            *(math.degrees(v) for v in (*imu.tilt_rad, float(imu.sigma[:2].max())))))
    if zero is not None:
        print("zero offsets [deg]: " + ", ".join(f"{j} {math.degrees(v):+.2f} (sd {math.degrees(zero.sd_rad[j]):.2f})"
                                                 for j, v in zero.offsets_rad.items()))
        print(f"  not measured: {', '.join(zero.not_measured) or 'none'} (the legs' kinematics do not see them)")
    if limb is not None:
        print("arms' and head's zero offsets [deg]: " + ", ".join(
            f"{j} {math.degrees(v):+.2f} (sd {math.degrees(limb.sd_rad[j]):.2f})" for j, v in limb.offsets_rad.items()))
        print(f"  not measured: {', '.join(limb.not_measured) or 'none'} (an upright axis carries no weight that turns)")
    if zero_failed is not None:
        print(f"zero offsets not measured: {zero_failed}")
    for line in result["changed"]:
        print(f"  {args.output}: {line}")
    return rc
