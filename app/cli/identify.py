"""``pushlab identify``: the experiments on the bus, then the fit (:mod:`app.lab.identify`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from app.cli.args import comma_list, robot_from_args
from app.lab.identify import Excitation, Experimenter, IdentifyError
from app.lab.identify_fit import fit
from app.lab.replay import Replay
from app.server.timing import loop_priority
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from backends.plant import found_for, nominal_plant, plant_from_dict, plant_to_toml
from controller.errors import ConfigError, UsageError
from controller.model import RobotModel


def identify(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    if not args.arm:
        raise UsageError("identify moves the robot: stand it on its feet, free to move, with a hand near it, "
                         "and pass --arm (torque goes on; a fall or a servo at its torque limit turns it off)")
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
    rm = RobotModel(config)
    nominal = nominal_plant(config, rm.model)
    groups = comma_list(args.groups, list(nominal.servo), "--groups", "plant group")
    dx = dataclasses.replace(dynamixel_config(config, port=args.port), read_current=True)
    ex = Excitation(step_deg=args.step_deg, lean_deg=args.lean_deg)
    backend = DynamixelBackend(config, dx)
    try:
        with loop_priority():  # the experiments run on the host's clock, the fit reads their timing
            backend.reset()
            backend.arm()
            experimenter = Experimenter(backend, config, rm, ex, log=log, dry_run=Replay(config, nominal).dry_run)
            recording = experimenter.everything(groups, lean=args.lean_deg > 0)
    except IdentifyError as exc:
        print(f"pushlab identify: {exc}", file=sys.stderr)
        return 1
    finally:
        backend.close()  # torque off
    if args.save_recording:
        arrays = {f"{name}/{k}": v for name, tr in recording.traces.items()
                  for k, v in vars(tr).items() if isinstance(v, np.ndarray)}
        for name, tr in recording.traces.items():  # the windows and the step's size, for a fit again
            arrays[f"{name}/marks"] = np.array(tr.marks, dtype=float).reshape(-1, 2)
            arrays[f"{name}/amplitude"] = np.array(tr.amplitude)
        arrays["bus/command_latency_s"] = np.array(recording.command_latency_s)
        arrays["bus/round_trip_s"] = np.array(recording.round_trip_s)
        np.savez_compressed(args.save_recording, **arrays)  # type: ignore[arg-type]
    result = fit(recording, config, baudrate=dx.baudrate, log=log)
    try:  # what identify writes, --plant must read: a fit outside the plant file's bounds is not written
        plant_from_dict(tomllib.loads(plant_to_toml(result.plant, result.report())), config, rm.model,
                        where="the identified plant")
    except ConfigError as exc:
        print(f"pushlab identify: the fit is not a robot: {exc}; nothing written (did the robot stand on its "
              "feet through the experiments?)", file=sys.stderr)
        return 1
    if args.output:
        Path(args.output).write_text(plant_to_toml(result.plant, result.report()))
        log(f"identify: wrote {args.output}")
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
        return 0
    print(f"\n{'group':24s} {'stiffness N*m/rad':>18s} {'x model':>8s} {'backlash deg':>13s}"
          f" {'damping N*m*s/rad':>18s} {'friction N*m':>13s}")
    for g, s in result.plant.servo.items():
        e = result.errors.get(f"step {g}")
        if e is None:
            print(f"{g:24s} {'(not stepped)':>18s}")
            continue
        k0 = nominal.servo[g].stiffness_Nm_per_rad
        mark = "" if found_for(result.report(), g, "damping_Nms_per_rad") else " (model's)"
        print(f"{g:24s} {s.stiffness_Nm_per_rad:18.3f} {s.stiffness_Nm_per_rad / k0:8.2f} "
              f"{math.degrees(s.backlash_rad):13.2f} {s.damping_Nms_per_rad:18.4f} {s.friction_Nm:13.4f}{mark}")
    p = result.plant
    if "torso.mass_kg" in result.identified and p.torso_mass_kg and nominal.torso_mass_kg:
        print(f"torso mass {p.torso_mass_kg:.3f} kg ({p.torso_mass_kg / nominal.torso_mass_kg:.2f} of the model's)")
    print("gyro bias " + ", ".join(f"{math.degrees(v):+.3f}" for v in p.gyro_bias_rad_s) + " deg/s; "
          f"bus response {1e3 * p.response_delay_s:.2f} ms")
    if "imu.tilt_bias_rad" in result.identified:
        print("IMU mounted turned by roll {:+.2f}, pitch {:+.2f} deg".format(*map(math.degrees, p.tilt_bias_rad)))
    if any(n.startswith("torso.com_offset_m") for n in result.identified):
        print("torso centre of mass off the model's by " + ", ".join(f"{1e3 * v:+.1f}" for v in p.torso_com_offset_m[:2])
              + " mm (x, y; only what the turn determines)")
    print("not identified (the model's values stand): " + ", ".join(result.not_identified))
    return 0
