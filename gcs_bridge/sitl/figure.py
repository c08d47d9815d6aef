"""The picture of a closed-loop run, like the paper's Figs. 10 and 13.

Obstacles (threats hatched), tasks, the flown tracks, and at the fault the
subsystems: each centre's communication circle and its links to its members
at the evaluation positions. Plotting stays here, away from the planners.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gcs_bridge.sitl.state import RunState
from planners.model import Scenario


def draw_field(sc: Scenario, state: RunState, snapshot: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")  # no screen: render to a file
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for o in sc.obstacles:
        ax.add_patch(
            Circle(
                o.center,
                o.radius,
                facecolor="#f4b8b8" if o.threat else "#cccccc",
                edgecolor="#a33" if o.threat else "#777",
                hatch="//" if o.threat else None,
                lw=1,
            )
        )
    colours = plt.get_cmap("tab10")
    for k, (uid, rec) in enumerate(sorted(state.uavs.items())):
        c = colours(k % 10)
        if rec.track:
            xs, ys = zip(*rec.track, strict=True)
            ax.plot(xs, ys, "-", color=c, lw=1.5, label=f"U{uid}")
            ax.plot(xs[-1], ys[-1], "o" if not rec.fault else "x", color=c, ms=7)
    evaluation = {u["id"]: u["position_m"] for u in snapshot["uavs"]}
    for inp in state.inputs:
        cpos = evaluation.get(inp.sid[0])
        if cpos is None:
            continue
        ax.add_patch(Circle(cpos, sc.comm_radius_m, fill=False, ls="--", color="#36c", lw=1))
        for m in inp.members:
            mp = m.pos
            if mp is None:
                continue
            ax.plot([cpos[0], mp[0]], [cpos[1], mp[1]], ":", color="#36c", lw=1)
            ax.plot(mp[0], mp[1], "s", mfc="none", color="#36c", ms=6)
    for t in sc.tasks:
        ax.plot(*t.position, "*", color="#d80", ms=16, mec="k")
        ax.annotate(
            f"T{t.id} ({t.priority.label})",
            t.position,
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
        )
    if sc.area_m:
        ax.set_xlim(0, sc.area_m[0])
        ax.set_ylim(0, sc.area_m[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"{sc.name}: flown tracks; subsystems at the fault (dashed: R)")
    if len(state.uavs) <= 12 and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
