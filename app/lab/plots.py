"""Plots (matplotlib, an optional dependency: ``pip install 'pushlab[plot]'``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("--plot needs matplotlib: pip install 'pushlab[plot]'") from exc
    return plt


def plot_envelope(env: dict, path: str | Path) -> None:
    """A bar chart per strategy set of the largest recovered impulse per direction, with the
    capture limit of each drawn as a black tick."""
    plt = _pyplot()
    rows = env["rows"]
    sets = list(dict.fromkeys(r["strategies"] for r in rows))
    dirs = sorted({r["direction_deg"] for r in rows})
    cell = {(r["strategies"], r["direction_deg"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(8, 4.5))
    width = 0.8 / len(sets)
    for i, s in enumerate(sets):
        xs = [d + (i - (len(sets) - 1) / 2) * width for d in range(len(dirs))]
        values = [cell[(s, d)]["recovered_Ns"] for d in dirs]
        limited = [(x, cell[(s, d)]["limit_Ns"]) for x, d in zip(xs, dirs, strict=True)
                   if cell[(s, d)]["limit_Ns"] is not None]  # no one-step limit where the legs are not known
        ax.bar(xs, values, width * 0.9, label=s)
        ax.scatter([x for x, _ in limited], [v for _, v in limited], marker="_", s=300, color="black", zorder=3,
                   label="capture limit" if i == 0 else None)
    ax.set_xticks(range(len(dirs)), [f"{d:g}°" for d in dirs])
    ax.set_xlabel("push direction (0° = pushed forward)")
    ax.set_ylabel(f"largest recovered impulse [N·s], {env['duration_s']:g} s pushes")
    ax.set_title(f"{env['robot']}: recovery envelope")
    ax.set_ylim(0, 1.12 * max(max(r["limit_Ns"] or 0.0, r["recovered_Ns"]) for r in rows))
    ax.legend(fontsize=8, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_recovery(result: Any, cols: list[str], rows: np.ndarray, feet_before: list[np.ndarray],
                  feet_after: list[np.ndarray], path: str | Path) -> None:
    """One push test seen from above and over time: the feet as they stood before the push
    (grey) and after it (blue: where a step put them), the true and the estimated CP and the
    CoM on the floor; beside it, the CP's distance from where it started, true and estimated,
    with the push and the verdict."""
    plt = _pyplot()
    c = {name: i for i, name in enumerate(cols)}

    def xy(name: str) -> np.ndarray:
        return rows[:, [c[f"{name}_x"], c[f"{name}_y"]]]

    t = rows[:, c["t"]]
    onset = result.push_at_s
    after = t >= onset - 0.05
    fig, (top, time_ax) = plt.subplots(1, 2, figsize=(10, 4.5), gridspec_kw={"width_ratios": [1.1, 1]})
    for outline, colour, label in ((feet_before, "0.6", "feet before"), (feet_after, "tab:blue", "feet after")):
        for i, foot in enumerate(outline):
            closed = np.vstack([foot, foot[:1]])
            top.fill(closed[:, 0], closed[:, 1], color=colour, alpha=0.25, label=label if i == 0 else None)
            top.plot(closed[:, 0], closed[:, 1], color=colour, lw=1)
    top.plot(*xy("com")[after].T, color="black", lw=1, label="CoM")
    top.plot(*xy("cp_true")[after].T, color="tab:red", lw=1.5, label="CP")
    top.plot(*xy("cp_est")[after].T, color="tab:orange", lw=1, ls="--", label="CP, estimated")
    push = rows[:, [c["push_fx"], c["push_fy"]]]
    pushing = np.linalg.norm(push, axis=1) > 0
    if pushing.any():
        at = xy("com")[np.argmax(pushing)]
        u = push[pushing].mean(axis=0)
        u = 0.05 * u / max(float(np.linalg.norm(u)), 1e-9)
        top.annotate("", xy=at + u, xytext=at, arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 2})
    top.set_aspect("equal")
    top.set_xlabel("x [m] (forward)")
    top.set_ylabel("y [m] (left)")
    top.legend(fontsize=7, loc="best")
    top.grid(alpha=0.3)
    start = xy("cp_true")[~after][-1] if (~after).any() else xy("cp_true")[0]
    time_ax.plot(t - onset, np.linalg.norm(xy("cp_true") - start, axis=1), color="tab:red", label="CP")
    time_ax.plot(t - onset, np.linalg.norm(xy("cp_est") - start, axis=1), color="tab:orange", ls="--",
                 label="CP, estimated")
    time_ax.axvline(0.0, color="tab:green", lw=1, label="push")
    time_ax.set_xlabel("time from the push [s]")
    time_ax.set_ylabel("CP distance from where it stood [m]")
    time_ax.legend(fontsize=7)
    time_ax.grid(alpha=0.3)
    verdict = "recovered" if result.recovered else (f"fell at {result.fell_at_s:.2f} s" if result.fell_at_s
                                                    else "not recovered")
    steps = f", {result.steps} step{'s' if result.steps != 1 else ''}" if "step" in result.strategies else ""
    push_text = f"{result.impulse_Ns:.2f} N·s" if result.impulse_Ns is not None else "the ball"
    duration = f" over {result.duration_s:g} s" if result.duration_s else ""
    fig.suptitle(f"{result.robot}: {push_text}{duration} from {result.direction_deg:g}°, "
                 f"{'+'.join(result.strategies) or 'controller off'}: {verdict}{steps}", fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
