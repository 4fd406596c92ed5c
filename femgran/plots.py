"""PNG plots of a run: front position, deposit profiles, and the final volume fraction.

They read the :class:`~femgran.run.RunResult` (and the solver's final state for the deposit), never
stdout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["run_plots"]


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def run_plots(result, solver, out: Path) -> list[Path]:
    """front.png (x_F and max speed over time, regimes shaded), deposit.png, state.png (final c)."""
    plt = _mpl()
    out = Path(out)
    s, summ = result.series, result.summary
    paths = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    x0 = summ["x0"]
    ax[0].plot(s["t"], (s["x_front"] - x0) / x0, "-o", ms=2)
    colours = {"acceleration": "tab:orange", "constant_velocity": "tab:green",
               "deceleration": "tab:blue"}
    for name, (ta, tb) in summ.get("front_phases", {}).items():
        for a in ax:  # the thesis's three regimes of the front (§5.1.1), shaded
            a.axvspan(ta, tb, color=colours[name], alpha=0.12, lw=0,
                      label=name.replace("_", " ") if a is ax[0] else None)
    if summ.get("front_phases"):
        ax[0].legend(fontsize=7, loc="upper left")
    ax[0].set_xlabel("t (s)")
    ax[0].set_ylabel("(x_F − x0)/x0")
    ax[0].set_title(f"{summ['scene']} ({summ['backend']}): u_F = {summ['front_speed_max']:.3g} m/s")
    ax[1].plot(s["t"], s["max_speed"])
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("max solid speed (m/s)")
    fig.tight_layout()
    paths.append(out / "front.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for tp, (x, h) in sorted(result.profiles.items()):
        ax.plot(x, h, label=f"t = {tp:g} s")
    x, h = solver.deposit_profile()
    ax.plot(x, h, "k", lw=2, label=f"final (t = {summ['t_end']:.3g} s)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("h = ∫c dy / c* (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "deposit.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    if hasattr(solver, "grid"):
        gr = solver.grid
        fig, ax = plt.subplots(figsize=(10, 10 * gr.height / gr.length + 1.2))
        im = ax.imshow(np.asarray(solver.c).T, origin="lower", extent=(0, gr.length, 0, gr.height),
                       vmin=0, vmax=solver.c_star, cmap="viridis", interpolation="nearest")
        fig.colorbar(im, ax=ax, label="c", shrink=0.8)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"volume fraction at t = {summ['t_end']:.3g} s")
        fig.tight_layout()
        paths.append(out / "state.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    elif hasattr(solver, "mesh"):  # the FEM's cells, gathered to rank 0 and drawn off-screen
        from femgran.io import cell_field_png

        png = cell_field_png(out / "state.png", solver.mesh, solver.c.x.array, "c",
                             title=f"volume fraction at t = {summ['t_end']:.3g} s",
                             clim=(0.0, solver.c_star))
        if png is not None:
            paths.append(png)
    return paths
