"""Plots (matplotlib, an optional dependency: ``pip install 'pushlab[plot]'``)."""

from __future__ import annotations

from pathlib import Path


def plot_envelope(env: dict, path: str | Path) -> None:
    """A bar chart per strategy set of the largest recovered impulse per direction, with the
    capture limit of each drawn as a black tick."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("--plot needs matplotlib: pip install 'pushlab[plot]'") from exc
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
