"""The stepping strategy's ``[stepping]`` table (and ``[stepping.backward]``) of a robot."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controller.config.fields import check_keys, need, number, whole
from controller.errors import ConfigError

MAX_STEPS = 100
"""The most steps ``max_steps`` allows until a reset."""


def bounded(default: float, lo: float, hi: float, *, backward: bool = True) -> Any:
    """A ``[stepping]`` number: its default and its bounds, written here once; ``backward``:
    whether a ``[stepping.backward]`` table may set it too."""
    return dataclasses.field(default=default, metadata={"bounds": (lo, hi), "backward": backward})


@dataclass(frozen=True)
class SteppingConfig:
    """The stepping strategy's numbers for one robot (``[stepping]`` in the robot TOML).

    Every number's default and bounds are in its field (:func:`bounded`); out of bounds is a
    :class:`~controller.errors.ConfigError` naming the key. Lengths in metres, times in
    seconds, angles in radians; "toward the step" is forward for a step forward.

    Attributes:
        legs: Per foot (in ``feet.bodies`` order), the leg's six joints from hip to ankle.
        swing_time_s: Lift-off to touch-down.
        step_height_m: Apex of the swing foot above the ground.
        max_forward_m, max_backward_m: Reach of the swing foot ahead of / behind the stance
            foot, sole centre to sole centre (``max_backward_m`` 0: it never steps back).
        max_outward_m, min_outward_m: How much wider than the standing stance a step is at
            most / at least.
        landing_s: After touch-down, the time to bring the pelvis over the new support polygon.
        lookahead_s: The trigger looks at the CP this far ahead on its current rate.
        crouch_m: How far the stance leg lowers the pelvis during the swing (0: it holds its
            angles).
        sink_m: How far the pelvis may sink below that planned height during the swing before
            the stance leg pushes it back up.
        lift_fraction, lower_fraction: The swing foot reaches its apex this fraction into the
            swing, and comes down over this last fraction of it.
        travel_start: Its travel along the floor starts this fraction into the swing.
        lead_s: The swing leg's joint targets run this far ahead of the planned angles' rate
            (a position servo lags its target).
        lean_rad: During the swing the pelvis is held pitched this far toward the step.
        landing_mix: After touch-down the pelvis goes from over the middle of the feet (0)
            toward over the CP seen at touch-down (1).
        landing_drop_m: And this much lower than at touch-down.
        landing_kp, landing_kd: From touch-down on, the legs move the pelvis against the CP
            error [m/m] and its rate [m*s/m]; both 0: the landing pose is held, then the balance
            laws take the legs back.
        yaw_hold: How much of the pelvis heading at the first step the legs hold (1: all of it).
        swing_pitch_rad: The swing sole turns this far about its lateral axis mid-swing (toe
            down on a step back, toe up on a step forward) and is flat again at touch-down.
        landing_lean_rad: From touch-down on, the pelvis is held pitched this far toward the
            step (negative: away from it).
        trigger_pitch_rad: A step starts only while the pelvis leans less than this toward it
            (0: however far it leans).
        trigger_margin_m: A step starts only once the looked-ahead CP is this far beyond the
            0-step capture region.
        trigger_cp_edge_m: And only while the CP itself, as the state has it now, is within
            this distance inside the support polygon's edge or beyond it: 0 steps only once
            the CP has left the polygon (the CoP alone can no longer hold it), whatever the
            look-ahead predicts; the default, 1 m, wherever it is.
        max_steps: Steps it takes at most until the next reset.
        lateral_steps: Whether it steps for a CP that leaves the capture region sideways.
        keyframes: A step played from keyframes instead of planned (empty: planned): one row of
            :data:`KEYFRAME_COLUMNS` every ``keyframe_s`` from the trigger on, relative to the
            nominal pose with the stance foot where it stands. The swing foot is in the air for
            ``swing_time_s``; the last row's pose becomes the new nominal. A backward table
            without ``keyframes`` takes this table's (``[]`` there: a planned step back).
        keyframe_s: The time between keyframes.
        keyframes_soft: The rows for the softest push that steps (empty: the nominal pose),
            as many as ``keyframes``. The motion blends from these to ``keyframes`` as the CP,
            ``keyframe_horizon_s`` ahead on its rate at the trigger, goes from
            ``keyframe_soft_m`` to ``keyframe_hard_m`` toward the step from the stance foot.
        keyframe_horizon_s, keyframe_soft_m, keyframe_hard_m: As above.
        backward: The profile for steps back (``[stepping.backward]``: these keys over this
            table's), or None: one profile serves both ways.
    """

    legs: tuple[tuple[str, ...], ...]
    swing_time_s: float = bounded(0.2, 0.08, 1.0)
    step_height_m: float = bounded(0.02, 0.005, 0.1)
    max_forward_m: float = bounded(0.12, 0.0, 0.5, backward=False)
    max_backward_m: float = bounded(0.10, 0.0, 0.5)
    max_outward_m: float = bounded(0.05, 0.0, 0.3)
    landing_s: float = bounded(0.3, 0.05, 2.0)
    lookahead_s: float = bounded(0.1, 0.0, 0.5)
    crouch_m: float = bounded(0.0, 0.0, 0.15)
    sink_m: float = bounded(0.0, 0.0, 0.15)
    min_outward_m: float = bounded(0.0, 0.0, 0.3)
    lift_fraction: float = bounded(0.5, 0.05, 0.95)
    lower_fraction: float = bounded(0.5, 0.05, 0.95)
    travel_start: float = bounded(0.0, 0.0, 0.8)
    lead_s: float = bounded(0.0, 0.0, 0.1)
    lean_rad: float = bounded(0.0, -0.5, 0.5)
    landing_mix: float = bounded(0.0, 0.0, 1.0)
    landing_drop_m: float = bounded(0.0, 0.0, 0.1)
    landing_kp: float = bounded(0.0, 0.0, 10.0)
    yaw_hold: float = bounded(1.0, 0.0, 1.0)
    landing_kd: float = bounded(0.0, 0.0, 2.0)
    swing_pitch_rad: float = bounded(0.0, -0.6, 0.6)
    landing_lean_rad: float = bounded(0.0, -0.8, 0.8)
    trigger_pitch_rad: float = bounded(0.0, 0.0, 1.5)
    max_steps: int = MAX_STEPS
    lateral_steps: bool = True
    trigger_margin_m: float = bounded(0.0, 0.0, 0.3)
    trigger_cp_edge_m: float = bounded(1.0, 0.0, 1.0)
    keyframes: tuple[tuple[float, ...], ...] = ()
    keyframe_s: float = bounded(0.08, 0.02, 0.3)
    keyframes_soft: tuple[tuple[float, ...], ...] = ()
    keyframe_horizon_s: float = bounded(0.3, 0.0, 1.0)
    keyframe_soft_m: float = bounded(0.0, 0.0, 0.5)
    keyframe_hard_m: float = bounded(0.0, 0.0, 0.5)
    backward: SteppingConfig | None = None

    def toward(self, back: bool) -> SteppingConfig:
        """The profile for a step back (``back``) or forward (and sideways)."""
        return self.backward if back and self.backward is not None else self


def numbers(*, backward: bool = False) -> dict[str, tuple[float, float, float]]:
    """The bounded numbers of a ``[stepping]`` table (``backward``: of a ``[stepping.backward]``
    one): key -> (default, low, high)."""
    out: dict[str, tuple[float, float, float]] = {}
    for f in dataclasses.fields(SteppingConfig):
        if "bounds" in f.metadata and (f.metadata["backward"] or not backward):
            lo, hi = f.metadata["bounds"]
            out[f.name] = (float(f.default), float(lo), float(hi))  # type: ignore[arg-type]  # bounded: a number
    return out


KEYFRAME_COLUMNS = ("pelvis_in_m", "pelvis_up_m", "pelvis_roll_rad", "pelvis_pitch_rad",
                    "swing_forward_m", "swing_up_m", "swing_pitch_rad")
"""The columns of a ``keyframes`` row (:class:`SteppingConfig`)."""
KEYFRAME_BOUNDS = (0.15, 0.15, 1.0, 1.0, 0.4, 0.15, 1.0)
"""The largest magnitude of each column of a ``keyframes`` row."""
_MAX_KEYFRAMES = 20


def _keyframes(table: Mapping[str, Any], key: str, where: str, default: tuple[tuple[float, ...], ...]
               ) -> tuple[tuple[float, ...], ...]:
    if key not in table:
        return default
    rows = need(table, key, list, where)
    if len(rows) > _MAX_KEYFRAMES:
        raise ConfigError(f"{where}.{key}: at most {_MAX_KEYFRAMES} rows, got {len(rows)}")
    out = []
    for i, row in enumerate(rows):
        if (not isinstance(row, list) or len(row) != len(KEYFRAME_COLUMNS)
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in row)):
            raise ConfigError(f"{where}.{key}[{i}]: {len(KEYFRAME_COLUMNS)} numbers, "
                              f"{', '.join(KEYFRAME_COLUMNS)}")
        for v, bound, name in zip(row, KEYFRAME_BOUNDS, KEYFRAME_COLUMNS, strict=True):
            if not math.isfinite(v) or abs(v) > bound:
                raise ConfigError(f"{where}.{key}[{i}]: {name} = {v} is outside [-{bound}, {bound}]")
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def _check_keyframes(sc: SteppingConfig, where: str) -> None:
    if sc.keyframes_soft and len(sc.keyframes_soft) != len(sc.keyframes):
        raise ConfigError(f"{where}.keyframes_soft: as many rows as keyframes ({len(sc.keyframes)}), "
                          f"got {len(sc.keyframes_soft)}")


def parse_stepping(table: Mapping[str, Any] | None, joints: tuple[str, ...], feet: tuple[str, ...],
              where: str) -> SteppingConfig | None:
    """Validate a ``[stepping]`` table (None: the robot does not step)."""
    if table is None:
        return None
    check_keys(table, {"legs", "max_steps", "lateral_steps", "backward", "keyframes", "keyframes_soft",
                        *numbers()}, where)
    legs = need(table, "legs", list, where)
    if len(legs) != len(feet) or len(feet) != 2:
        raise ConfigError(f"{where}.legs: one joint list per foot ({len(feet)} feet), got {len(legs)}; "
                          "stepping needs two feet")
    seen: set[str] = set()
    for i, leg in enumerate(legs):
        if not isinstance(leg, list) or len(leg) != 6 or not all(isinstance(j, str) for j in leg):
            raise ConfigError(f"{where}.legs[{i}]: six joint names, hip to ankle")
        for j in leg:
            if j not in joints:
                raise ConfigError(f"{where}.legs[{i}]: {j!r} is not in joints")
            if j in seen:
                raise ConfigError(f"{where}.legs: {j!r} is in both legs")
            seen.add(j)
    values: dict[str, Any] = {k: number(table, k, where, d, lo=lo, hi=hi) for k, (d, lo, hi) in numbers().items()}
    out = SteppingConfig(
        legs=tuple(tuple(leg) for leg in legs),
        **values,
        max_steps=whole(table, "max_steps", where, MAX_STEPS, lo=1, hi=MAX_STEPS),
        lateral_steps=bool(need(table, "lateral_steps", bool, where)) if "lateral_steps" in table else True,
        keyframes=_keyframes(table, "keyframes", where, ()),
        keyframes_soft=_keyframes(table, "keyframes_soft", where, ()),
    )
    _check_outward(out, where)
    _check_keyframes(out, where)
    if "backward" not in table:
        return out
    back_where = f"{where}.backward"
    back_table = need(table, "backward", dict, where)
    back_numbers = numbers(backward=True)
    check_keys(back_table, {"keyframes", "keyframes_soft", *back_numbers}, back_where)
    back_values: dict[str, Any] = {k: number(back_table, k, back_where, getattr(out, k), lo=lo, hi=hi)
                                   for k, (_, lo, hi) in back_numbers.items()}
    back = dataclasses.replace(out, **back_values,
                               keyframes=_keyframes(back_table, "keyframes", back_where, out.keyframes),
                               keyframes_soft=_keyframes(back_table, "keyframes_soft", back_where, out.keyframes_soft))
    if back.max_backward_m <= 0.0:
        raise ConfigError(f"{back_where}.max_backward_m: a backward profile needs a reach back above 0")
    _check_outward(back, back_where)
    _check_keyframes(back, back_where)
    return dataclasses.replace(out, backward=back)


def _check_outward(sc: SteppingConfig, where: str) -> None:
    if sc.min_outward_m > sc.max_outward_m:
        raise ConfigError(f"{where}.min_outward_m ({sc.min_outward_m}) is more than max_outward_m "
                          f"({sc.max_outward_m})")


def overlay_stepping(own: Mapping[str, Any] | None, overlay: Mapping[str, Any], where: str,
                     robot_where: str) -> dict:
    """A robot's ``[stepping]`` table with a stepping file's over it, key by key.

    The file holds a ``[stepping]`` table, a ``[stepping.backward]`` one, or both; its keys
    replace the robot's (those of ``[stepping.backward]`` the robot's backward ones), and
    the result is validated as the robot's own would be. Profiles that work in the
    simulation but are not ones to run on the real robot live in such a file
    (``robots/surena_mini/stepping-sim.toml``), and ``--stepping FILE`` loads it."""
    check_keys(overlay, {"stepping"}, where)
    table = need(overlay, "stepping", dict, where)
    if own is None:
        raise ConfigError(f"{where}: robot config {robot_where} has no [stepping] table to apply it to")
    merged = {**own, **{k: v for k, v in table.items() if k != "backward"}}
    if "backward" in table:
        back = need(table, "backward", dict, f"{where}: stepping")
        own_back = own.get("backward", {})
        merged["backward"] = {**(own_back if isinstance(own_back, dict) else {}), **back}
    return merged


