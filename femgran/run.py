"""A run is a function of a scene: ``run(scene, backend) -> RunResult``.

The time loop asks the backend's solver for one step at a time and hands the state to its
subscribers at every output time: the diagnostics recorder (always), and when an output folder
is given the CSV/JSON writers, the ParaView writer and the PNG plots. A solver that fails stops
the loop with ``status = "diverged"`` and a message naming time, step, place and field; what was
written so far stays. Backends are registered in :data:`BACKENDS`.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from femgran.diagnostics import FRONT_THRESHOLD, front_phases, front_position, summarise
from femgran.scene import Scene

__all__ = ["RunResult", "run", "BACKENDS", "register_backend"]

BACKENDS: dict[str, Callable[[Scene], Any]] = {}


def register_backend(name: str):
    """Register a solver factory ``factory(scene) -> solver`` under ``name``."""

    def deco(factory):
        BACKENDS[name] = factory
        return factory

    return deco


@register_backend("fv")
def _fv(scene: Scene):
    from femgran.fv.solver import FVSolver

    return FVSolver(scene)


@register_backend("fem")
def _fem(scene: Scene):
    from femgran.fem.solver import FEMSolver

    return FEMSolver(scene)


@dataclass
class RunResult:
    """What a run produced: the run-contract summary and the diagnostic time series."""

    summary: dict[str, Any]
    series: dict[str, np.ndarray]
    profiles: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    out: Path | None = None

    @property
    def status(self) -> str:
        """``completed``, ``diverged`` or ``interrupted``."""
        return self.summary["status"]


class _Recorder:
    """Diagnostics at output times, from the solver's state."""

    def __init__(self, scene: Scene, solver):
        self.scene = scene
        self.solver = solver
        self.rows: list[dict[str, float]] = []
        self.profiles: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.threshold = FRONT_THRESHOLD * scene.h0
        self.masses0 = solver.masses()

    def record(self, wall: float, info=None) -> dict[str, float]:
        s = self.solver
        x, h = s.deposit_profile()
        masses = s.masses()
        drift = [(m - m0) / m0 if m0 > 0 else 0.0 for m, m0 in zip(masses, self.masses0)]
        row = {
            "t": s.t,
            "step": s.n,
            "x_front": front_position(x, h, self.threshold),
            "wall_height": float(h[0]),
            "max_speed": s.max_speed(),
            "kinetic_energy": s.kinetic_energy(),
            "p_corner": s.corner_pressure(),
            "mass_drift": max(drift, key=abs),
            "c_overshoot": s.overshoot(),
            "iterations": info.iterations if info else 0,
            "wall_time": wall,
        }
        names = s.species_names()
        for name, m in zip(names, masses):
            row[f"mass_{name}"] = m
        if len(names) > 1 and hasattr(s, "species_fields"):
            row.update(self._species_row(names))
        self.rows.append(row)
        for tp in self.scene.output.profile_times:
            if tp not in self.profiles and s.t >= tp - 0.5 * s.dt:
                self.profiles[tp] = (x.copy(), h.copy())
        return row

    def _species_row(self, names) -> dict[str, float]:
        """Centre of mass and front of every species, segregation and layering (two species)."""
        from femgran.diagnostics import species_diagnostics

        xc, yc, cs = self.solver.species_fields()
        dy = float(yc[0, 1] - yc[0, 0])
        d = species_diagnostics(xc, yc, cs, dy, self.scene.h0, self.scene.species[0].packing,
                                self.threshold)
        row = {}
        for a, name in enumerate(names):
            for key in ("x_cm", "y_cm", "x_front"):
                row[f"{key}_{name}"] = d.pop(f"{key}_{a}")
        row.update(d)
        return row

    def series(self) -> dict[str, np.ndarray]:
        keys = self.rows[0].keys()
        return {k: np.array([r[k] for r in self.rows], dtype=float) for k in keys}


def run(
    scene: Scene,
    backend: str = "fv",
    out: str | Path | None = None,
    progress: bool = False,
    solver=None,
) -> RunResult:
    """Simulate ``scene`` with ``backend`` until ``time.t_end`` or rest.

    Args:
        scene: a validated scene.
        backend: a key of :data:`BACKENDS`: ``"fv"`` (finite-volume reference) or ``"fem"``.
        out: output folder for summary.json, timeseries.csv, ParaView files and PNGs.
        progress: show a progress bar (rank 0).
        solver: an already built solver (to continue a run); built from the scene otherwise.

    Returns:
        The :class:`RunResult`; ``summary["status"]`` tells how it ended.
    """
    if backend not in BACKENDS:
        from femgran.scene import SceneError

        raise SceneError([f"--backend: must be one of {', '.join(BACKENDS)}, got {backend!r}"])
    wall0 = time.perf_counter()
    solver = solver if solver is not None else BACKENDS[backend](scene)
    writer = _Writers(scene, solver, Path(out)) if out is not None else None
    rec = _Recorder(scene, solver)
    rec.record(0.0)
    if writer:
        writer.fields()
    status, message = "completed", ""
    tm = scene.time
    interval = tm.output_interval
    next_out = interval
    timings: dict[str, float] = {}
    iters = lcp = fric = substeps = 0
    not_converged = 0
    peak_speed = 0.0
    rest_count = 0
    bar = _progress(tm.t_end) if progress else None
    info = None
    try:
        while solver.t < tm.t_end - 1e-9 * tm.t_end:
            info = solver.step()
            iters += info.iterations
            lcp += info.lcp_iterations
            fric += info.friction_iterations
            substeps += getattr(info, "substeps", 1)
            not_converged += 0 if info.converged else 1
            for k, v in info.timings.items():
                timings[k] = timings.get(k, 0.0) + v
            if bar:
                bar.update(max(0.0, min(solver.dt, bar.total - bar.n)))
            if solver.t >= next_out - 0.5 * solver.dt:
                next_out += interval
                row = rec.record(time.perf_counter() - wall0, info)
                if writer:
                    writer.fields()
                peak_speed = max(peak_speed, row["max_speed"])
                at_rest = row["max_speed"] < tm.rest_speed and peak_speed >= 10 * tm.rest_speed
                rest_count = rest_count + 1 if at_rest else 0
                if tm.stop_at_rest and rest_count >= 2:
                    break
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted at t = {solver.t:.4g} s"
    except Exception as exc:  # noqa: BLE001 - a failing solve ends the run, output kept
        from femgran.fv.solver import SolverDiverged

        if not isinstance(exc, (SolverDiverged, FloatingPointError, ArithmeticError)):
            raise
        status, message = "diverged", str(exc)
        rec.record(time.perf_counter() - wall0, info)
    finally:
        if bar:
            bar.close()
    wall = time.perf_counter() - wall0
    series = rec.series()
    summary = {
        "backend": backend,
        "scene": scene.name,
        "status": status,
        "message": message or f"{status} at t = {solver.t:.4g} s after {solver.n} steps",
        **solver.describe(),
        "dt": solver.dt,
        "steps": solver.n,
        "t_end": solver.t,
        "wall_time_s": wall,
        "wall_time_per_phase_s": timings,
        "iterations_mean": iters / max(solver.n, 1),
        "lcp_iterations_mean": lcp / max(solver.n, 1),
        "friction_iterations_mean": fric / max(solver.n, 1),
        "steps_not_converged": not_converged,
        "substeps": substeps,
        **summarise(scene, series),
        "front_phases": front_phases(series["t"], series["x_front"]),
    }
    summary["species"] = [
        {"name": name, "mass_kg_per_m": float(series[f"mass_{name}"][-1])}
        for name in solver.species_names()
    ]
    for entry in summary["species"]:  # per-species diagnostics (several species)
        for key in ("x_front", "x_cm", "y_cm"):
            if f"{key}_{entry['name']}" in series:
                entry[key] = float(series[f"{key}_{entry['name']}"][-1])
    for key in ("segregation_index", "top_layer_thickness"):
        if key in series:
            summary[f"{key}_final"] = float(series[key][-1])
    result = RunResult(summary, series, rec.profiles, Path(out) if out is not None else None)
    if writer:
        writer.finish(result)
    return result


def _progress(total: float):
    from tqdm import tqdm

    return tqdm(total=total, unit="s", unit_scale=False, bar_format="{l_bar}{bar}| {n:.3f}/"
                "{total:.3f} s [{elapsed}<{remaining}]")


class _Writers:
    """summary.json, timeseries.csv, profiles.csv, ParaView series and PNG plots."""

    def __init__(self, scene: Scene, solver, out: Path):
        self.scene, self.solver, self.out = scene, solver, out
        out.mkdir(parents=True, exist_ok=True)
        (out / "scene.toml").write_text(scene.to_toml())
        self.pv = solver.paraview_writer(out) if scene.output.paraview else None

    def fields(self) -> None:
        if self.pv is not None:
            self.pv.write(self.solver)

    def finish(self, result: RunResult) -> None:
        out = self.out
        if self.pv is not None:
            self.pv.close()
        (out / "summary.json").write_text(json.dumps(_jsonable(result.summary), indent=2))
        with open(out / "timeseries.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            keys = list(result.series)
            w.writerow(keys)
            for row in zip(*(result.series[k] for k in keys)):
                w.writerow([f"{v:.10g}" for v in row])
        if result.profiles:
            with open(out / "profiles.csv", "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["t", "x", "h"])
                for tp, (x, h) in sorted(result.profiles.items()):
                    for xi, hi in zip(x, h):
                        w.writerow([tp, f"{xi:.6g}", f"{hi:.6g}"])
        if self.scene.output.png:
            from femgran.plots import run_plots

            run_plots(result, self.solver, out)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
