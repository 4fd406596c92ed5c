"""Speed–accuracy, stability and speed campaigns (DESIGN.md §7): run specs → CSV, JSON, PNG.

A campaign is data: a list of :class:`RunSpec` (a method label, a backend, ``--set`` overrides
for :func:`femgran.scenes.resolve` and a number of MPI ranks). :func:`execute` runs every spec
in its own folder under the campaign's output folder, each in its own process — serial runs as
``python -m femgran.bench DIR``, parallel ones as ``mpiexec -n N python -m femgran.bench DIR`` —
so that peak memory (``ru_maxrss``), the JIT form cache and a crash belong to one run only. The
worker calls :func:`femgran.run.run` and writes the run contract's ``summary.json`` and
``timeseries.csv`` plus ``bench.json`` (the summary, the front curve, the final deposit profile
and the memory of every rank). :func:`analyse` then adds the errors of every run:

- ``err_front_*``: max over the output times of |x_F − x_F,ref| / h0 (the reference's curve
  interpolated linearly in time);
- ``err_deposit_*``: max over x of |h − h_ref| / h0 of the deposit thickness h(x) = ∫c dy/c* at
  the final time (the reference interpolated in x);

against the finest run of the same method (``_self``: smallest h, then smallest Δt, serial) and
against the finest run of the FV reference (``_fv``: method ``fv projection``); and
``err_uf_thesis`` = |u_F − u_F,th|/u_F,th with u_F,th = √(2 g h_e), h_e/h0 from the thesis's fit
(5.2) (√(2 g h0) without friction, §5.1.2). The thesis gives the runout only as a figure (5.4c),
so it is reported, not scored.

A stability run is classified (:func:`classify`) from the message of the solver's own checks
(both backends check finiteness, bounds of c and energy growth every step and stop with a
message that names the failure): ``stable``, ``oscillating`` (c outside [0, c*] beyond the
tolerance, or energy growth), ``diverged`` (non-finite values, a Courant limit, or a nonlinear
or linear solver failure), ``unconverged`` (completed, but some steps ended the fixed-point
iterations of step (xi) unconverged, which the solvers accept) and ``unsupported`` (an option
the backend refuses in ``check_supported``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import re
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = [
    "RunSpec",
    "Method",
    "METHODS",
    "accuracy_specs",
    "stability_specs",
    "speed_specs",
    "execute",
    "analyse",
    "classify",
    "pareto_front",
    "fastest_within",
    "write_csv",
    "environment",
    "chart_pareto",
    "chart_fronts",
    "chart_stability",
    "chart_speed",
    "campaign",
    "add_parser",
]

#: Method of the FV reference that every run is also compared with.
FV_REFERENCE = "fv projection"
#: Sub-step timings reported per step, in this order (other keys go to ``ms_other``); "rejected"
#: is the work of the attempts that a Courant halving redid as two half steps.
PHASES = ("predictor", "friction", "pressure", "turbulence", "transport", "checks", "rejected")
#: Overrides every campaign applies before the user's ``--set``: no field files or PNGs per
#: run (the campaign's charts are the output), and a fixed end time so runs compare at one t.
CAMPAIGN_DEFAULTS = ("output.paraview=false", "output.png=false", "time.stop_at_rest=false")
#: Further defaults of the stability map: an output interval as long as its largest Δt.
STABILITY_DEFAULTS = ("time.output_interval=0.05",)
#: Accuracy stated for the README table: front curve within 2 % of h0 of the reference.
ACCURACY = 0.02
#: Outcomes of a stability run and their chart colours.
OUTCOMES = {
    "stable": "tab:green",
    "unconverged": "tab:olive",
    "oscillating": "tab:orange",
    "diverged": "tab:red",
    "unsupported": "tab:gray",
    "invalid": "tab:brown",
    "crashed": "black",
    "timeout": "tab:purple",
}

CSV_COLUMNS = (
    "campaign", "run", "method", "backend", "element", "coulomb", "rheology", "friction",
    "inflow", "sign_width", "viscosity_floor", "max_halvings", "h", "dt", "ranks", "status",
    "outcome", "message", "fail_step", "fail_time", "cells", "dofs", "steps", "substeps", "t_end",
    "wall_time_s", "process_wall_s", "ms_per_step",
    *(f"ms_{p}" for p in PHASES), "ms_other", "setup_and_io_s",
    "iterations_mean", "lcp_iterations_mean", "friction_iterations_mean", "steps_not_converged",
    "peak_rss_mb", "aspect_ratio", "x0", "h0", "front_speed_max", "front_speed_bounded",
    "h_e_over_h0", "runout", "x_front_final", "time_to_rest",
    "mass_drift_rel", "c_overshoot_max",
    "ref_self", "err_front_self", "err_deposit_self",
    "ref_fv", "err_front_fv", "err_deposit_fv",
    "uf_thesis", "err_uf_thesis", "h_e_over_h0_thesis",
)


# ---------------------------------------------------------------------------------------------
# Campaigns as data


@dataclass(frozen=True)
class Method:
    """A discretisation choice: backend plus the overrides that select it (no resolution)."""

    label: str
    backend: str
    overrides: tuple[str, ...] = ()
    width_key: str | None = None  # the key of its Coulomb regularisation width, if any


#: Every method the backends declare. The FEM element pairs other than rt0-dg0 and the
#: non-donor transports are declared scene choices that ``check_supported`` refuses: they are
#: kept so that the campaign shows them as ``unsupported`` with the solver's message.
METHODS: tuple[Method, ...] = (
    Method("fv projection", "fv", ("numerics.fv.friction=projection",)),
    Method("fv regularised", "fv", ("numerics.fv.friction=regularised",),
           "numerics.fv.sign_width"),
    # the donor inflow rule (numerics.fv.inflow / numerics.fem.inflow): a packed cell weighs an
    # emptier donor's inflow at c_up/c* and faces that carry nothing are held
    Method("fv projection donor", "fv", ("numerics.fv.friction=projection",
                                         "numerics.fv.inflow=donor")),
    Method("fem rt0-dg0 thesis projection", "fem", ("numerics.fem.friction=projection",)),
    Method("fem rt0-dg0 thesis projection donor", "fem", ("numerics.fem.friction=projection",
                                                          "numerics.fem.inflow=donor")),
    Method("fem rt0-dg0 tensor regularised", "fem",
           ("physics.coulomb=tensor", "numerics.fem.friction=regularised"),
           "numerics.fem.sign_width"),
    # the thesis's component form as the lab-frame viscous step (femgran.fem.viscous)
    Method("fem rt0-dg0 thesis regularised", "fem",
           ("physics.coulomb=thesis", "numerics.fem.friction=regularised"),
           "numerics.fem.sign_width"),
    # the same tensor form on unstructured triangles (RT1/DG0, two-point facet mass)
    Method("fem rt1-dg0 unstructured tensor regularised", "fem",
           ("geometry.mesh=unstructured", "physics.coulomb=tensor",
            "numerics.fem.friction=regularised"), "numerics.fem.sign_width"),
    Method("fem rt0-dg0 tensor mu(I)", "fem",
           ("physics.coulomb=tensor", "numerics.fem.friction=regularised",
            "physics.rheology=mu_i"), "numerics.fem.sign_width"),
    Method("fem taylor-hood", "fem", ("numerics.fem.element=taylor-hood",)),
    Method("fem p1p1-pspg", "fem", ("numerics.fem.element=p1p1-pspg",)),
    Method("fem rt0-dg0 dg1-limited", "fem", ("numerics.fem.transport=dg1-limited",)),
    Method("fem rt0-dg0 supg", "fem", ("numerics.fem.transport=supg",)),
)


def _method(label: str) -> Method:
    for m in METHODS:
        if m.label == label:
            return m
    raise KeyError(f"bench method: unknown {label!r}; known: {', '.join(m.label for m in METHODS)}")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign.

    Attributes:
        method: the method label (runs of one label form a refinement family).
        backend: ``fv`` or ``fem``.
        overrides: ``--set`` overrides of the method and resolution (after the campaign's).
        ranks: MPI ranks (1: serial).
        h: cell size Δx (FV) or h (FEM) (m).
        dt: time step Δt (s).
        params: further options shown in the CSV (sign width, viscosity floor, halvings).
    """

    method: str
    backend: str
    overrides: tuple[str, ...]
    ranks: int = 1
    h: float = 0.0
    dt: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Folder name of the run: method, resolution and ranks, file-system safe."""
        extra = "".join(f"-{k}{v:g}" if isinstance(v, float) else f"-{k}{v}"
                        for k, v in sorted(self.params.items()))
        text = f"{self.method}-h{self.h:g}-dt{self.dt:g}{extra}-n{self.ranks}"
        return re.sub(r"[^A-Za-z0-9.+_-]+", "_", text.replace("(", "").replace(")", ""))


def make_spec(method: Method | str, h: float, dt: float, ranks: int = 1,
              **params: Any) -> RunSpec:
    """A run of ``method`` at cell size ``h`` (m) and time step ``dt`` (s).

    ``params`` may give ``sign_width`` (the method's regularisation width: m/s for FV, 1/s for
    FEM), ``viscosity_floor`` (FEM η_min, Pa s) and ``max_halvings`` (Courant halvings).
    """
    m = _method(method) if isinstance(method, str) else method
    key = "dx" if m.backend == "fv" else "h"
    ov = [*m.overrides, f"numerics.{m.backend}.{key}={h!r}", f"numerics.{m.backend}.dt={dt!r}"]
    for name, value in params.items():
        if name == "sign_width":
            if m.width_key is None:
                raise ValueError(f"bench: method {m.label!r} has no regularisation width")
            ov.append(f"{m.width_key}={value!r}")
        elif name == "viscosity_floor":
            ov.append(f"numerics.fem.viscosity_floor={value!r}")
        elif name == "max_halvings":
            ov.append(f"numerics.{m.backend}.max_halvings={int(value)}")
        else:
            raise ValueError(f"bench: unknown run parameter {name!r}")
    return RunSpec(m.label, m.backend, tuple(ov), ranks, h, dt, dict(params))


def accuracy_specs(quick: bool = False) -> list[RunSpec]:
    """The speed–accuracy grid on a column-collapse scene (DESIGN.md §7, issue 5).

    Every supported method at 3 mesh levels (h = 2, 1, 0.5 cm) and Δt = 2.5 ms; a second
    Δt (1.25 ms); a second regularisation width; 2 MPI ranks for the FEM at the finest level;
    each refused option once. ``quick`` runs the extra Δt and width at the middle level only,
    2 ranks for the projection method only, μ(I) at 2 levels and the FV regularised sign at
    h = 4 and 2 cm only (about 10 minutes on 2 cores); the full grid adds h = 2.5 mm and runs
    every combination.
    """
    levels = (0.02, 0.01, 0.005) if quick else (0.02, 0.01, 0.005, 0.0025)
    dts = (2.5e-3, 1.25e-3)
    widths = {"fv": (1.0e-3, 1.0e-2), "fem": (1.0e-3, 1.0e-1)}
    specs: list[RunSpec] = []
    for m in METHODS:
        if m.label in ("fem taylor-hood", "fem p1p1-pspg", "fem rt0-dg0 dg1-limited",
                       "fem rt0-dg0 supg"):
            specs.append(make_spec(m, levels[1], dts[0]))
            continue
        if quick and m.label == "fem rt0-dg0 tensor mu(I)":
            specs += [make_spec(m, h, dts[0]) for h in levels[:2]]
            continue
        if quick and m.label == "fv regularised":
            # its predictor is re-solved in every fixed-point iteration and the iterations
            # often reach their limit: 108 s for 0.6 s at 2 cm (measured), so the quick grid
            # takes it at 4 and 2 cm only
            specs += [make_spec(m, h, dts[0]) for h in (0.04, 0.02)]
            specs.append(make_spec(m, 0.04, dts[0], sign_width=widths["fv"][1]))
            continue
        grid_dt = dts if not quick else dts[:1]
        specs += [make_spec(m, h, dt) for h in levels for dt in grid_dt]
        if quick:
            specs.append(make_spec(m, levels[1], dts[1]))
        if m.width_key is not None:
            w = widths[m.backend][1]
            at = levels[1:2] if quick else levels[:-1]
            specs += [make_spec(m, h, dts[0], sign_width=w) for h in at]
        if m.backend == "fem" and (not quick or m.label == "fem rt0-dg0 thesis projection"):
            specs.append(make_spec(m, levels[-1], dts[0], ranks=2))
    return specs


def stability_specs(quick: bool = False) -> list[RunSpec]:
    """The stability map: Δt from well inside to well beyond the transport limit, per method.

    The donor-cell transport is explicit: its limit is an outflow Courant number
    u Δt/h ≈ 1, i.e. Δt ≈ h/√(2 g h0) ≈ 5 ms at h = 1 cm for h0 = 0.2 m. Δt runs from 1.25 to
    50 ms (quick: 2.5, 10 and 50 ms) at h = 2 and 1 cm, with output every 50 ms
    (:data:`STABILITY_DEFAULTS`, since Δt may not exceed the output interval); per
    method: the FV with and without its stabilisation (Courant halvings 6 / 0); the FV
    regularised sign at two widths (quick: one, at 2 cm only); the FEM thesis form with and
    without its Courant halvings (the declared PSPG pair is refused, and shown once); the FEM
    tensor form at two widths and in the inviscid limit (viscosity floor η_min = 0 instead of
    the grain-scale floor).
    """
    levels = (0.02, 0.01)
    dts = (2.5e-3, 1.0e-2, 5.0e-2) if quick else (1.25e-3, 2.5e-3, 5.0e-3, 1.0e-2, 2.0e-2,
                                                   5.0e-2)
    specs: list[RunSpec] = []
    for h in levels:
        for dt in dts:
            specs.append(make_spec("fv projection", h, dt, max_halvings=6))
            specs.append(make_spec("fv projection", h, dt, max_halvings=0))
            if not quick or h == levels[0]:  # slow: its predictor is re-solved per iteration
                specs.append(make_spec("fv regularised", h, dt, sign_width=1.0e-3))
            if not quick:
                specs.append(make_spec("fv regularised", h, dt, sign_width=1.0e-1))
            specs.append(make_spec("fem rt0-dg0 thesis projection", h, dt, max_halvings=6))
            specs.append(make_spec("fem rt0-dg0 thesis projection", h, dt, max_halvings=0))
            specs.append(make_spec("fem rt0-dg0 tensor regularised", h, dt, sign_width=1.0e-3))
            if not quick:
                specs.append(make_spec("fem rt0-dg0 tensor regularised", h, dt,
                                       sign_width=1.0e-1))
            specs.append(make_spec("fem rt0-dg0 tensor regularised", h, dt, viscosity_floor=0.0))
    specs.append(make_spec("fem p1p1-pspg", levels[0], dts[0]))
    return specs


#: Thesis set 1 at the thesis's resolution (Δx = 7.14 mm, Δt = 2.5 ms, L = 1.5 m, H = 2 h0).
SPEED_OVERRIDES = ("initial.aspect_ratio=3", "geometry.length=1.5", "time.t_end=1.5",
                   "time.output_interval=0.025")
DRY = ("physics.fluid=none", "physics.collisions=false")


def speed_specs(backend: str = "all", ranks: Iterable[int] = (1, 2)) -> list[RunSpec]:
    """Thesis set 1, a = 3, at the thesis's resolution to t = 1.5 s (issues 3 and 4).

    Both backends: the scene as given (set1: air with k–ε and the collisional stress) and dry;
    the FEM on each of ``ranks``.
    """
    h, dt = 7.14e-3, 2.5e-3
    specs: list[RunSpec] = []
    fv = make_spec("fv projection", h, dt)
    if backend in ("fv", "all"):
        specs.append(dataclasses.replace(fv, method="fv projection dry",
                                         overrides=SPEED_OVERRIDES + DRY + fv.overrides))
    if backend in ("fem", "all"):
        for n in ranks:
            s = make_spec("fem rt0-dg0 thesis projection", h, dt, ranks=n)
            specs.append(dataclasses.replace(s, method="fem rt0-dg0 thesis projection dry",
                                             overrides=SPEED_OVERRIDES + DRY + s.overrides))
    if backend in ("fv", "all"):  # the longest last
        specs.append(dataclasses.replace(fv, method="fv projection (scene physics)",
                                         overrides=SPEED_OVERRIDES + fv.overrides))
    if backend in ("fem", "all"):
        for n in ranks:
            s = make_spec("fem rt0-dg0 thesis projection", h, dt, ranks=n)
            specs.append(dataclasses.replace(
                s, method="fem rt0-dg0 thesis projection (scene physics)",
                overrides=SPEED_OVERRIDES + s.overrides))
    return specs


#: Figure 5.4 of the thesis: dry columns without collisions, a = h0/x0 from 1 to 10 (x0 by the
#: scene: 0.1 m up to a = 4.5, 0.05 m above), on its 1.5 m channel, to 2 s, sampled at the
#: thesis's 50 frames per second.
ASPECTS = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)
ASPECTS_FRICTIONLESS = (1.0, 3.0, 10.0)
ASPECT_OVERRIDES = DRY + ("geometry.length=1.5", "time.t_end=2.0", "time.output_interval=0.02")
#: Without friction on a 3 m channel to 0.8 s, so that no front reaches the far wall (a = 10:
#: x_F = 1.80 m at 0.8 s). The a = 1 front runs at dx_F/dt = 1.55–1.62 m/s to 0.66 s and then
#: surges to 2.8 m/s as the sheet left behind thins, the same on the 1.5 and 3 m channels.
FRICTIONLESS = ("physics.friction=false", "geometry.length=3.0", "time.t_end=0.8")
#: The checks of issue 3: h_e/h0 within this fraction of the fit (5.2); without friction u_F
#: within this fraction of √(2 g h0).
ACCURACY_ASPECT = 0.15
ACCURACY_FRICTIONLESS = 0.10


def aspect_specs(quick: bool = False, backend: str = "fv", h: float | None = None,
                 dt: float | None = None) -> list[RunSpec]:
    """Figure 5.4: u_F, h_e/h0 and the runout against a, with and without Coulomb friction.

    At the thesis's resolution (Δx = 7.14 mm, Δt = 2.5 ms) for a in :data:`ASPECTS` with
    friction and :data:`ASPECTS_FRICTIONLESS` without; ``quick``: 1 cm cells, a = 1, 2, 3, 6,
    10 with friction and a = 2 without; ``h``, ``dt`` replace the resolution. Every a is a
    method of its own (its label names it), so that no run is scored against another column.
    """
    h = h or (0.01 if quick else 7.14e-3)
    dt = dt or 2.5e-3
    with_friction = (1.0, 2.0, 3.0, 6.0, 10.0) if quick else ASPECTS
    without = (2.0,) if quick else ASPECTS_FRICTIONLESS
    label = {"fv": "fv projection", "fem": "fem rt0-dg0 thesis projection"}
    specs: list[RunSpec] = []
    for b in (("fv", "fem") if backend == "all" else (backend,)):
        base = make_spec(label[b], h, dt)
        for a, extra in [*((a, ()) for a in with_friction),
                         *((a, FRICTIONLESS) for a in without)]:
            kind = "frictionless" if extra else "friction"
            specs.append(dataclasses.replace(
                base, method=f"{b} {kind} a={a:g}",
                overrides=(*ASPECT_OVERRIDES, f"initial.aspect_ratio={a!r}", *extra,
                           *base.overrides)))
    return specs


# ---------------------------------------------------------------------------------------------
# Running


def _python() -> str:
    return sys.executable


def _mpiexec() -> str:
    return str(Path(sys.executable).parent / "mpiexec")


def execute(spec: RunSpec, scene: str, base: Iterable[str], out: Path, timeout: float = 3600.0,
            reuse: bool = False) -> dict[str, Any]:
    """Run one spec in its own process and folder; return its ``bench.json`` record.

    Args:
        spec: the run.
        scene: packaged scene name or TOML path.
        base: overrides applied before the spec's (campaign defaults, then the user's).
        out: the campaign folder; the run goes to ``out/spec.name``.
        timeout: wall-time limit of the process (s); the run is then ``timeout``.
        reuse: keep an existing record of the same spec instead of running again.

    Returns:
        The record: ``status``, ``summary``, ``series`` (t, x_front), ``profile`` (x, h),
        ``rss_mb`` per rank, ``process_wall_s``, and the spec.
    """
    run_dir = Path(out) / spec.name
    run_dir.mkdir(parents=True, exist_ok=True)
    job = json.loads(json.dumps({"scene": str(scene), "backend": spec.backend,
                                 "overrides": [*base, *spec.overrides],
                                 "spec": dataclasses.asdict(spec)}))  # as read back
    record_path = run_dir / "bench.json"
    if reuse and record_path.is_file():
        old = json.loads(record_path.read_text())
        if {k: v for k, v in old.get("job", {}).items() if k != "dir"} == job:
            return old
    (run_dir / "job.json").write_text(json.dumps(job, indent=2))
    record_path.unlink(missing_ok=True)
    cmd = [_python(), "-m", "femgran.bench", str(run_dir)]
    if spec.ranks > 1:
        cmd = [_mpiexec(), "-n", str(spec.ranks), *cmd]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
           "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    t0 = time.perf_counter()
    # its own process group, so that a timeout ends mpiexec's ranks too, not only mpiexec
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        _end_group(proc, run_dir)
        record = {"status": "timeout", "message": f"process exceeded {timeout:g} s", "job": job,
                  "process_wall_s": time.perf_counter() - t0}
        record_path.write_text(json.dumps(record, indent=2))
        return record
    wall = time.perf_counter() - t0
    (run_dir / "stderr.txt").write_text(stderr[-20000:])
    if record_path.is_file():
        record = json.loads(record_path.read_text())
    else:
        tail = stderr.strip().splitlines()[-5:]
        record = {"status": "crashed",
                  "message": f"exit status {code}: " + " | ".join(tail)[-600:]}
    record["job"] = job
    record["process_wall_s"] = wall
    record_path.write_text(json.dumps(record, indent=2))
    return record


def _end_group(proc: subprocess.Popen, run_dir: Path) -> None:
    """End every process of the run (mpiexec, its proxy, the ranks), then reap it.

    The process group first; then, on Linux, any process whose command line names the run's
    folder: MPICH's proxy may start the ranks outside mpiexec's group, and a rank that outlives
    a killed mpiexec would go on using a core.
    """
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        t_end = time.perf_counter() + 10.0
        while time.perf_counter() < t_end:
            try:
                proc.communicate(timeout=0.2)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(proc.pid, 0)  # is any member of the group left?
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            continue
        break
    t_end = time.perf_counter() + 10.0
    while time.perf_counter() < t_end:
        left = _processes_naming(run_dir)
        if not left:
            return
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        time.sleep(0.1)


def _processes_naming(run_dir: Path) -> list[int]:
    """PIDs of live processes whose command line holds ``run_dir`` (Linux /proc; else none)."""
    proc_root = Path("/proc")
    if not proc_root.is_dir():
        return []
    key = str(run_dir).encode()
    pids = []
    for entry in proc_root.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if key in (entry / "cmdline").read_bytes():
                state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
                if state != "Z":  # a zombie has ended; its parent reaps it
                    pids.append(int(entry.name))
        except (OSError, IndexError):
            pass
    return pids


def _worker(run_dir: Path) -> int:
    """Inside the run's process (every rank): run the job and write ``bench.json`` on rank 0."""
    job = json.loads((run_dir / "job.json").read_text())
    from mpi4py import MPI

    from femgran import scenes
    from femgran.run import BACKENDS, run
    from femgran.scene import SceneError

    comm = MPI.COMM_WORLD
    record: dict[str, Any] = {}
    solver = None
    try:
        scene = scenes.resolve(job["scene"], job["overrides"])
    except SceneError as exc:
        scene, record = None, {"status": "invalid", "message": str(exc).replace("\n", " ")}
    try:
        solver = BACKENDS[job["backend"]](scene) if scene is not None else None
    except SceneError as exc:  # check_supported: an option the backend refuses
        record = {"status": "unsupported", "message": str(exc).replace("\n", " ")}
    if scene is not None and solver is not None:
        result = run(scene, job["backend"], out=run_dir if comm.rank == 0 else None,
                     solver=solver)
        x, h = solver.deposit_profile()
        record = {
            "status": result.status,
            "message": result.summary["message"],
            "summary": result.summary,
            "series": {k: result.series[k].tolist() for k in ("t", "x_front", "kinetic_energy")},
            "profile": {"x": np.asarray(x).tolist(), "h": np.asarray(h).tolist()},
        }
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    record["rss_mb"] = comm.gather(rss, root=0)
    if comm.rank == 0:
        from femgran.run import _jsonable

        (run_dir / "bench.json").write_text(json.dumps(_jsonable(record), indent=2))
    return 0


# ---------------------------------------------------------------------------------------------
# Analysis


_FAILURE_CLASSES = (
    ("oscillating", ("above the packing", "negative volume fraction", "energy growth")),
    ("diverged", ("non-finite", "courant", "not converged", "did not converge", "diverged",
                  "not reached")),
)


def classify(record: dict[str, Any]) -> str:
    """Outcome of a run: stable | unconverged | oscillating | diverged | unsupported | ...

    From the status and the message of the solver's checks (see the module docstring).
    """
    status = record.get("status")
    if status in ("unsupported", "invalid", "crashed", "timeout"):
        return status
    if status == "completed":
        nc = (record.get("summary") or {}).get("steps_not_converged", 0) or 0
        return "unconverged" if nc > 0 else "stable"
    msg = str(record.get("message", "")).lower()
    for outcome, keys in _FAILURE_CLASSES:
        if any(k in msg for k in keys):
            return outcome
    return "diverged"


def _front_error(run: dict, ref: dict, h0: float) -> float:
    t, x = np.asarray(run["series"]["t"]), np.asarray(run["series"]["x_front"])
    tr, xr = np.asarray(ref["series"]["t"]), np.asarray(ref["series"]["x_front"])
    ok = t <= tr[-1] * (1 + 1e-9)
    if not ok.any():
        return math.nan
    return float(np.max(np.abs(x[ok] - np.interp(t[ok], tr, xr))) / h0)


def _deposit_error(run: dict, ref: dict, h0: float, dt: float) -> float:
    s, sr = run["summary"], ref["summary"]
    if abs(s["t_end"] - sr["t_end"]) > 0.5 * max(dt, sr["dt"]):
        return math.nan
    x, h = np.asarray(run["profile"]["x"]), np.asarray(run["profile"]["h"])
    xr, hr = np.asarray(ref["profile"]["x"]), np.asarray(ref["profile"]["h"])
    return float(np.max(np.abs(h - np.interp(x, xr, hr))) / h0)


def _finest(records: list[dict]) -> dict | None:
    ok = [r for r in records if r["status"] == "completed"]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["spec"]["h"], r["spec"]["dt"], r["spec"]["ranks"],
                                  len(r["spec"]["params"])))


def _thesis_front_speed(summary: dict, overrides: list[str]) -> float | None:
    """u_F of the thesis: √(2 g h_e) with the fit (5.2), or √(2 g h0) without friction."""
    from femgran.closures.scales import equivalent_height_ratio

    a, h0 = summary.get("aspect_ratio"), summary.get("h0")
    if a is None or h0 is None:
        return None
    frictionless = "physics.friction=false" in overrides
    if frictionless:
        return math.sqrt(2 * 9.81 * h0)
    if not 1.0 <= a <= 16.0:
        return None
    return math.sqrt(2 * 9.81 * float(equivalent_height_ratio(a)) * h0)


def analyse(records: list[dict[str, Any]], campaign: str = "", compare: bool = True
            ) -> list[dict[str, Any]]:
    """CSV rows (:data:`CSV_COLUMNS`) of executed runs, with their errors and outcome.

    ``compare=False`` leaves out the errors against other runs (``_self``, ``_fv``): for a
    campaign whose runs are different scenes (the aspect ratios of figure 5.4).
    """
    for r in records:
        r["spec"] = r["job"]["spec"]
    by_method: dict[str, list[dict]] = {}
    for r in records:
        by_method.setdefault(r["spec"]["method"], []).append(r)
    fv_ref = _finest(by_method.get(FV_REFERENCE, []))
    if fv_ref is None:
        fv_ref = _finest([r for r in records if r["spec"]["backend"] == "fv"])
    rows = []
    for r in records:
        sp, sm = r["spec"], r.get("summary") or {}
        ov = r["job"]["overrides"]
        opts = _options(ov)
        row: dict[str, Any] = {k: "" for k in CSV_COLUMNS}
        row.update(
            campaign=campaign, run=Path(r["job"].get("dir", "")).name or _spec_name(sp),
            method=sp["method"], backend=sp["backend"], h=sp["h"], dt=sp["dt"],
            ranks=sp["ranks"], status=r["status"], outcome=classify(r),
            message=str(r.get("message", "")).replace("\n", " "),
            process_wall_s=r.get("process_wall_s", ""),
            **opts,
        )
        if sm:
            steps = max(sm.get("steps", 0), 1)
            phases = sm.get("wall_time_per_phase_s", {})
            loop = sum(phases.values())  # time inside the solvers' steps
            row.update({k: sm.get(k, "") for k in (
                "cells", "dofs", "steps", "substeps", "t_end", "wall_time_s", "iterations_mean",
                "lcp_iterations_mean", "friction_iterations_mean", "steps_not_converged",
                "aspect_ratio", "x0", "h0", "front_speed_max", "front_speed_bounded",
                "h_e_over_h0", "runout", "x_front_final", "time_to_rest",
                "mass_drift_rel", "c_overshoot_max")})
            row["ms_per_step"] = 1e3 * sm["wall_time_s"] / steps
            for p in PHASES:
                row[f"ms_{p}"] = 1e3 * phases.get(p, 0.0) / steps
            # the rest of the wall time: solver set-up (mesh, forms, JIT), diagnostics, output
            # and any sub-step not in PHASES
            row["ms_other"] = 1e3 * (sm["wall_time_s"] - sum(phases.get(p, 0.0) for p in PHASES)
                                     ) / steps
            row["setup_and_io_s"] = sm["wall_time_s"] - loop
            if r["status"] != "completed":
                row["fail_step"], row["fail_time"] = sm.get("steps"), sm.get("t_end")
            uf = _thesis_front_speed(sm, ov)
            if uf:
                row["uf_thesis"] = uf
                row["err_uf_thesis"] = abs(sm["front_speed_max"] - uf) / uf
                row["h_e_over_h0_thesis"] = uf**2 / (2 * 9.81 * sm["h0"])
        if r.get("rss_mb"):
            row["peak_rss_mb"] = float(sum(r["rss_mb"]))
        if r["status"] == "completed" and compare:
            h0 = sm["h0"]
            for tag, ref in (("self", _finest(by_method[sp["method"]])), ("fv", fv_ref)):
                if ref is None:
                    continue
                row[f"ref_{tag}"] = _spec_name(ref["spec"])
                row[f"err_front_{tag}"] = _front_error(r, ref, h0)
                row[f"err_deposit_{tag}"] = _deposit_error(r, ref, h0, sp["dt"])
        rows.append(row)
    return rows


def _spec_name(sp: dict) -> str:
    return RunSpec(sp["method"], sp["backend"], tuple(sp["overrides"]), sp["ranks"], sp["h"],
                   sp["dt"], sp["params"]).name


def _options(overrides: list[str]) -> dict[str, Any]:
    """Element, Coulomb form, rheology, friction and widths as given by the last overrides."""
    out = {"element": "", "coulomb": "thesis", "rheology": "coulomb", "friction": "projection",
           "inflow": "packed", "sign_width": "", "viscosity_floor": "", "max_halvings": ""}
    keys = {
        "numerics.fem.element": "element", "physics.coulomb": "coulomb",
        "physics.rheology": "rheology", "numerics.fv.friction": "friction",
        "numerics.fem.friction": "friction", "numerics.fv.inflow": "inflow",
        "numerics.fem.inflow": "inflow", "numerics.fv.sign_width": "sign_width",
        "numerics.fem.sign_width": "sign_width", "numerics.fem.viscosity_floor":
        "viscosity_floor", "numerics.fv.max_halvings": "max_halvings",
        "numerics.fem.max_halvings": "max_halvings",
    }
    for ov in overrides:
        k, _, v = ov.partition("=")
        if k in keys:
            out[keys[k]] = v
    if any(o.startswith("numerics.fem.") for o in overrides) and not out["element"]:
        out["element"] = "rt0-dg0"
    return out


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated (cost, error) points, by increasing cost.

    A point is on the front when no other point is both cheaper and at least as accurate.
    """
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _approximations(rows: list[dict], key: str, backend: str) -> list[dict]:
    """Completed runs of ``backend`` with a ``key`` error that approximate their reference.

    Left out: a run that is its own reference (error exactly 0) and a run of the same method at
    the reference's h and Δt on another number of ranks (the same discretisation, round-off
    from it).
    """
    def disc(r):
        return r.get("method"), r.get("h"), r.get("dt")

    refs = {disc(r) for r in rows if _num(r.get(key)) == 0 and r.get("h") is not None}
    return [r for r in rows if r["backend"] == backend and r["status"] == "completed"
            and _num(r[key]) is not None and _num(r[key]) > 0 and disc(r) not in refs]


def fastest_within(rows: list[dict], tol: float = ACCURACY, key: str = "err_front_self"
                   ) -> dict[str, dict | None]:
    """Per backend, the fastest completed run whose ``key`` error is <= ``tol`` (h0 units).

    Only runs that approximate their reference count (:func:`_approximations`).
    """
    out: dict[str, dict | None] = {}
    for backend in sorted({r["backend"] for r in rows}):
        ok = [r for r in _approximations(rows, key, backend) if _num(r[key]) <= tol]
        out[backend] = min(ok, key=lambda r: r["wall_time_s"]) if ok else None
    return out


def _num(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def write_csv(rows: list[dict], path: Path) -> Path:
    """One row per run with :data:`CSV_COLUMNS`."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()
                        if k in CSV_COLUMNS})
    return path


def environment(argv: list[str] | None = None) -> dict[str, Any]:
    """Versions, cores, load and commit of the machine a campaign ran on."""
    from importlib import metadata

    versions = {}
    for name in ("dolfinx-solver-real", "fenics-basix", "fenics-ffcx", "fenics-ufl", "mpi4py",
                 "mpich", "numpy", "scipy", "matplotlib", "femgran"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    probe = ("import json, femgran, dolfinx; from petsc4py import PETSc; from mpi4py import MPI;"
             "print(json.dumps({'dolfinx': dolfinx.__version__, 'petsc': '.'.join(map(str,"
             " PETSc.Sys.getVersion())), 'mpi': MPI.Get_library_version().splitlines()[0]}))")
    try:
        done = subprocess.run([_python(), "-c", probe], capture_output=True, text=True,
                              timeout=120)
        versions.update(json.loads(done.stdout.strip().splitlines()[-1]))
    except (subprocess.SubprocessError, ValueError, IndexError):
        pass
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit = None
    try:
        root = Path(__file__).resolve().parents[1]
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        commit = f"{commit}{'+dirty' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join(argv) if argv is not None else " ".join(sys.argv),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_available": len(os.sched_getaffinity(0)),
        "memory_mb": os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**20,
        "load_average": os.getloadavg(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "git": commit,
        "versions": versions,
    }


# ---------------------------------------------------------------------------------------------
# Charts (matplotlib, Agg). Each returns the labels of the series it drew, for the tests.


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_MARKERS = "osD^v<>pP*Xh"


def _method_styles(methods: list[str]) -> dict[str, tuple[str, str]]:
    colors = [f"C{i % 10}" for i in range(len(methods))]
    return {m: (colors[i], _MARKERS[i % len(_MARKERS)]) for i, m in enumerate(methods)}


def chart_pareto(rows: list[dict], path: Path, key: str = "err_front_fv",
                 title: str = "") -> dict[str, Any]:
    """Error against wall time on log axes, one marker per method, with the Pareto front.

    Runs whose error is 0 (the reference itself) or not finite are left out.

    Returns:
        ``labels`` (the methods drawn, legend order), ``front`` (run names on the front) and
        ``path``.
    """
    plt = _plt()
    pts = [(float(r["wall_time_s"]), _num(r[key]), r) for r in rows
           if r["status"] == "completed" and _num(r[key]) and _num(r["wall_time_s"])]
    methods = list(dict.fromkeys(r["method"] for *_, r in pts))
    style = _method_styles(methods)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    labels = []
    for m in methods:
        mine = [(w, e, r) for w, e, r in pts if r["method"] == m]
        color, marker = style[m]
        for w, e, r in mine:
            filled = int(r["ranks"]) == 1
            ax.plot(w, e, marker, color=color, ms=7, mfc=color if filled else "none")
        ax.plot([], [], marker, color=color, label=m)
        labels.append(m)
    front = pareto_front([(w, e) for w, e, _ in pts])
    if front:
        ax.step([pts[i][0] for i in front], [pts[i][1] for i in front], "k--", where="post",
                lw=1, label="Pareto front")
    ax.axhline(ACCURACY, color="0.6", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel(f"{key.replace('_', ' ')} (/h0)")
    ax.set_title(title or "speed–accuracy (open markers: 2 MPI ranks)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"labels": labels, "front": [pts[i][2]["run"] for i in front], "path": Path(path)}


def chart_fronts(rows: list[dict], records: list[dict], path: Path) -> dict[str, Any]:
    """Front-position curves (x_F − x0)/x0 over t of all completed runs on one plot.

    Colour per method, thinner lines for coarser meshes.
    """
    plt = _plt()
    done = [(row, rec) for row, rec in zip(rows, records) if rec["status"] == "completed"]
    methods = list(dict.fromkeys(row["method"] for row, _ in done))
    style = _method_styles(methods)
    hs = sorted({float(row["h"]) for row, _ in done})
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for m in methods:
        ax.plot([], [], "-", color=style[m][0], label=m)
    for row, rec in done:
        sm = rec["summary"]
        t, x = np.asarray(rec["series"]["t"]), np.asarray(rec["series"]["x_front"])
        lw = 0.6 + 1.6 * hs.index(float(row["h"])) / max(len(hs) - 1, 1)
        ax.plot(t, (x - sm["x0"]) / sm["x0"], color=style[row["method"]][0], lw=2.8 - lw,
                alpha=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("(x_F − x0)/x0")
    ax.set_title("front position of every run (thicker: finer mesh)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"labels": methods, "path": Path(path)}


def _variant(row: dict) -> str:
    parts = [row["method"]]
    for k, name in (("max_halvings", "halvings"), ("sign_width", "δ"),
                    ("viscosity_floor", "η_min")):
        if row.get(k) not in ("", None):
            parts.append(f"{name}={row[k]}")
    return " ".join(parts)


def chart_stability(rows: list[dict], out: Path) -> dict[str, Any]:
    """One map per method variant: Δt × h, colour = outcome; ``stability.png`` in ``out``.

    The axes are the campaign's Δt and h values, equally spaced; a failed run shows the step
    at which its check stopped it.
    """
    plt = _plt()
    variants = list(dict.fromkeys(_variant(r) for r in rows))
    dts = sorted({float(r["dt"]) for r in rows})
    hs = sorted({float(r["h"]) for r in rows})
    n = len(variants)
    cols = min(n, 3)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 2.6 * nrows), squeeze=False)
    for ax, v in zip(axes.flat, variants):
        for r in (r for r in rows if _variant(r) == v):
            i, j = dts.index(float(r["dt"])), hs.index(float(r["h"]))
            ax.scatter(i, j, s=420, marker="s", c=OUTCOMES.get(r["outcome"], "black"),
                       edgecolors="k")
            if r["outcome"] not in ("stable", "unsupported", "invalid") and r["fail_step"] != "":
                ax.annotate(f"{r['fail_step']}", (i, j), ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(dts)), [f"{d * 1e3:g}" for d in dts], fontsize=7)
        ax.set_yticks(range(len(hs)), [f"{h * 1e2:g}" for h in hs], fontsize=7)
        ax.set_xlim(-0.6, len(dts) - 0.4)
        ax.set_ylim(-0.6, len(hs) - 0.4)
        ax.set_title(v, fontsize=8)
        ax.set_xlabel("Δt (ms)", fontsize=8)
        ax.set_ylabel("h (cm)", fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    seen = list(dict.fromkeys(r["outcome"] for r in rows))
    handles = [plt.Line2D([], [], marker="s", ls="", color=OUTCOMES.get(o, "black"), label=o)
               for o in seen]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8,
               title="outcome (number: step at which the run was stopped)", title_fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path = Path(out) / "stability.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return {"labels": variants, "outcomes": seen, "path": path}


def chart_speed(rows: list[dict], path: Path) -> dict[str, Any]:
    """Time per step split by sub-step, one stacked bar per run."""
    plt = _plt()
    done = [r for r in rows if _num(r["ms_per_step"])]
    labels = [f"{r['method'].replace(' (', chr(10) + '(')}\n{r['ranks']} rank(s)" for r in done]
    fig, ax = plt.subplots(figsize=(max(5, 2.2 * len(done)), 4.5))
    bottom = np.zeros(len(done))
    for p in (*PHASES, "other"):
        vals = np.array([_num(r[f"ms_{p}"]) or 0.0 for r in done])
        ax.bar(range(len(done)), vals, bottom=bottom, label=p)
        bottom += vals
    ax.plot(range(len(done)), [float(r["ms_per_step"]) for r in done], "k_", ms=30,
            label="wall time / step")
    ax.set_xticks(range(len(done)), labels, fontsize=7)
    ax.set_ylabel("ms per step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"labels": labels, "path": Path(path)}


def _aspect_points(rows: list[dict], frictionless: bool) -> list[dict]:
    """Completed rows of one friction setting, by increasing aspect ratio."""
    tag = " frictionless a=" if frictionless else " friction a="
    done = [r for r in rows if tag in r["method"] and _num(r["front_speed_max"])]
    return sorted(done, key=lambda r: (r["backend"], float(r["aspect_ratio"])))


def runout_slopes(rows: list[dict], split: float = 3.0) -> dict[str, tuple[float, float]]:
    """Per backend, the log–log slopes of the runout against a below and above ``split``.

    (x_F − x0)/x0 at the end of the run, least squares on the points with a ≤ split and
    a ≥ split (the break of slope of figure 5.4c is a change of these two slopes). NaN where
    fewer than two points.
    """
    out: dict[str, tuple[float, float]] = {}
    pts = _aspect_points(rows, frictionless=False)
    for backend in sorted({r["backend"] for r in pts}):
        a = np.array([float(r["aspect_ratio"]) for r in pts if r["backend"] == backend])
        ro = np.array([float(r["runout"]) for r in pts if r["backend"] == backend])
        slopes = []
        for sel in (a <= split, a >= split):
            ok = sel & (ro > 0)
            slopes.append(float(np.polyfit(np.log(a[ok]), np.log(ro[ok]), 1)[0])
                          if ok.sum() >= 2 else math.nan)
        out[backend] = (slopes[0], slopes[1])
    return out


def chart_aspect(rows: list[dict], path: Path) -> dict[str, Any]:
    """Figure 5.4: u_F/√(g x0), h_e/h0 against the fit (5.2), and the runout, against a."""
    from femgran.closures.scales import equivalent_height_ratio

    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    a_fit = np.linspace(1.0, 16.0, 200)
    fit = np.asarray(equivalent_height_ratio(a_fit), dtype=float)
    ax[0].plot(a_fit, np.sqrt(2 * fit * a_fit), "k-", lw=1, label="thesis fit (5.2)")
    ax[0].plot(a_fit, np.sqrt(2 * a_fit), "k--", lw=1, label="√(2 g h0) (frictionless)")
    ax[1].plot(a_fit, fit, "k-", lw=1, label="thesis fit (5.2)")
    ax[1].fill_between(a_fit, (1 - ACCURACY_ASPECT) * fit, (1 + ACCURACY_ASPECT) * fit,
                       color="0.85", label=f"±{ACCURACY_ASPECT:.0%}")
    slopes = runout_slopes(rows)
    for frictionless in (False, True):
        pts = _aspect_points(rows, frictionless)
        for backend in sorted({r["backend"] for r in pts}):
            mine = [r for r in pts if r["backend"] == backend]
            a = np.array([float(r["aspect_ratio"]) for r in mine])
            uf = np.array([float(r["front_speed_max"]) for r in mine])
            x0 = np.array([float(r["x0"]) for r in mine])
            he = np.array([float(r["h_e_over_h0"]) for r in mine])
            style = dict(marker="s" if frictionless else "o", mfc="none" if frictionless
                         else None, color="C1" if backend == "fem" else "C0", ls="none")
            tag = f"{backend} {'frictionless' if frictionless else 'φ = 26°'}"
            ax[0].plot(a, uf / np.sqrt(9.81 * x0), label=tag, **style)
            bounded = np.array([_num(r.get("front_speed_bounded")) or np.nan for r in mine])
            h0 = np.array([float(r["h0"]) for r in mine])
            ax[0].plot(a, bounded / np.sqrt(9.81 * x0), marker="+", color=style["color"],
                       ls="none", label=f"{tag}, bounded by the fastest grain")
            if not frictionless:
                ax[1].plot(a, he, label=tag, **style)
                ax[1].plot(a, bounded**2 / (2 * 9.81 * h0), marker="+", color=style["color"],
                           ls="none", label=f"{tag}, bounded by the fastest grain")
                ro = np.array([float(r["runout"]) for r in mine])
                rest = np.array([_num(r["time_to_rest"]) is not None for r in mine])
                lo, hi = slopes.get(backend, (math.nan, math.nan))
                ax[2].plot(a, ro, label=f"{tag}: slopes {lo:.2f} (a ≤ 3), {hi:.2f} (a ≥ 3)",
                           **style)
                ax[2].plot(a[~rest], ro[~rest], "x", color="r", ls="none",
                           label="not at rest at the end" if backend == "fv" else None)
    top = 1.2  # h_e/h0 panel: points above are drawn on its edge with their value
    for line in list(ax[1].get_lines()):
        x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        for xi, yi in zip(x[y > top], y[y > top]):
            ax[1].annotate(f"{yi:.2f} ↑", (xi, top), ha="center", va="top", fontsize=7,
                           color=line.get_color())
    ax[1].set_ylim(0.0, top)
    ax[0].set_ylabel("u_F / √(g x0)")
    ax[1].set_ylabel("h_e / h0 = u_F² / (2 g h0)")
    ax[2].set_ylabel("(x_F − x0) / x0 at the end of the run")
    ax[2].set_xscale("log")
    ax[2].set_yscale("log")
    for a_ in ax:
        a_.set_xlabel("a = h0 / x0")
        a_.legend(fontsize=7)
    fig.suptitle("dry columns without collisions (thesis figure 5.4)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"path": Path(path), "runout_slopes": slopes}


def aspect_table(rows: list[dict], tol: float = ACCURACY_ASPECT,
                 tol_free: float = ACCURACY_FRICTIONLESS) -> str:
    """Markdown: u_F and h_e/h0 against the fit (5.2), runout and rest, one line per column.

    Each u_F twice: max dx_F/dt (the thesis's definition) and bounded by the fastest grain
    (``front_speed_bounded``, :func:`femgran.diagnostics.front_speed_max`). The error is that of
    h_e/h0 against the fit with friction, that of u_F against √(2 g h0) without (§5.1.2).
    """
    from femgran.closures.scales import equivalent_height_ratio

    lines = ["| backend | friction | a | x0 (m) | thesis | u_F (m/s) | h_e/h0 | error |"
             " u_F bounded (m/s) | h_e/h0 | error | (x_F − x0)/x0 | at rest (s) |"
             " wall time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for frictionless in (False, True):
        for r in _aspect_points(rows, frictionless):
            a, h0 = float(r["aspect_ratio"]), float(r["h0"])
            free_fall = math.sqrt(2 * 9.81 * h0)
            ref = free_fall if frictionless else float(equivalent_height_ratio(a))
            cells = []
            for key in ("front_speed_max", "front_speed_bounded"):
                uf = _num(r.get(key))
                if uf is None:
                    cells.append("– | – | –")
                    continue
                he = uf**2 / (2 * 9.81 * h0)
                err = (uf if frictionless else he) / ref - 1.0
                mark = "" if abs(err) <= (tol_free if frictionless else tol) else " ✗"
                cells.append(f"{uf:.3f} | {he:.3f} | {err:+.1%}{mark}")
            rest = _num(r["time_to_rest"])
            thesis = f"u_F {ref:.3f} m/s" if frictionless else f"h_e/h0 {ref:.3f}"
            lines.append(
                f"| {r['backend']} | {'none' if frictionless else '26°'} | {a:g} |"
                f" {float(r['x0']):g} | {thesis} | {cells[0]} | {cells[1]} |"
                f" {float(r['runout']):.2f} | {'no' if rest is None else f'{rest:.2f}'} |"
                f" {float(r['wall_time_s']):.0f} |")
    lines.append(f"\n✗: with friction h_e/h0 off the fit (5.2) by more than {tol:.0%}, without"
                 f" u_F off √(2 g h0) by more than {tol_free:.0%} (the checks of issue 3).")
    for backend, slopes in runout_slopes(rows).items():
        lo, hi = ("– (one point)" if math.isnan(v) else f"{v:.2f}" for v in slopes)
        lines.append(f"\nRunout against a ({backend}, log–log): slope {lo} for a ≤ 3,"
                     f" {hi} for a ≥ 3.")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# A campaign end to end


def campaign(kind: str, scene: str, specs: list[RunSpec], out: Path,
             overrides: Iterable[str] = (), timeout: float = 3600.0, reuse: bool = False,
             log=None, argv: list[str] | None = None) -> dict[str, Any]:
    """Run ``specs`` one after the other and write ``runs.csv``, ``environment.json`` and charts.

    Args:
        kind: ``accuracy``, ``stability``, ``speed`` or ``aspect`` (which charts are drawn).
        scene: packaged scene name or TOML path.
        specs: the runs.
        out: campaign folder.
        overrides: the user's ``--set`` overrides (after :data:`CAMPAIGN_DEFAULTS`).
        timeout: wall-time limit per run (s).
        reuse: keep records of runs already done with the same job.
        log: callable receiving one line per run (progress), or None.
        argv: the command line, for ``environment.json``.

    Returns:
        ``rows``, ``records``, ``charts`` (name → chart result), ``table`` (accuracy) and paths.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = environment(argv)
    old_env = out / "environment.json"
    if reuse and old_env.is_file():  # the runs kept were timed under the earlier load
        old = json.loads(old_env.read_text())
        env["earlier_runs"] = old.get("earlier_runs") or {
            k: old.get(k) for k in ("date", "command", "load_average", "load_average_end")}
    base = [*CAMPAIGN_DEFAULTS, *(STABILITY_DEFAULTS if kind == "stability" else ()),
            *overrides]
    records = []
    for i, spec in enumerate(specs, 1):
        rec = execute(spec, scene, base, out, timeout=timeout, reuse=reuse)
        rec["job"]["dir"] = str(out / spec.name)
        records.append(rec)
        if log:
            sm = rec.get("summary") or {}
            log(f"[{i}/{len(specs)}] {spec.name}: {rec['status']}"
                + (f", {sm['wall_time_s']:.1f} s, {sm['steps']} steps" if sm else "")
                + ("" if rec["status"] == "completed" else f" — {rec.get('message', '')[:160]}"))
    rows = analyse(records, f"{kind}-{Path(scene).stem}", compare=kind != "aspect")
    env["load_average_end"] = os.getloadavg()
    (out / "environment.json").write_text(json.dumps(env, indent=2))
    write_csv(rows, out / "runs.csv")
    charts: dict[str, Any] = {}
    table = None
    if kind == "accuracy":
        charts["pareto_fv"] = chart_pareto(rows, out / "pareto.png", "err_front_fv",
                                           "front-curve error vs the finest FV run")
        charts["pareto_self"] = chart_pareto(rows, out / "pareto-self.png", "err_front_self",
                                             "front-curve error vs the finest run of the method")
        charts["fronts"] = chart_fronts(rows, records, out / "fronts.png")
        table = accuracy_table(rows)
        (out / "table.md").write_text(table)
    elif kind == "stability":
        charts["stability"] = chart_stability(rows, out)
    elif kind == "speed":
        charts["speed"] = chart_speed(rows, out / "speed.png")
    elif kind == "aspect":
        charts["aspect"] = chart_aspect(rows, out / "aspect.png")
        table = aspect_table(rows)
        (out / "table.md").write_text(table)
    return {"rows": rows, "records": records, "charts": charts, "table": table, "out": out,
            "environment": env}


def accuracy_table(rows: list[dict], tol: float = ACCURACY) -> str:
    """Markdown: per backend, the fastest run reaching ``tol`` (front curve, h0 units)."""
    lines = [
        f"| backend | criterion (front curve within {tol:.0%} of h0 of …) | fastest run | h (m) |"
        " Δt (s) | ranks | wall time (s) | error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, what in (("err_front_self", "the finest run of its method"),
                      ("err_front_fv", "the finest FV run")):
        for backend, r in fastest_within(rows, tol, key).items():
            if r is None:  # say how close the most accurate run came
                done = _approximations(rows, key, backend)
                if not done:
                    lines.append(f"| {backend} | {what} | none reaches it | | | | | |")
                    continue
                r = min(done, key=lambda x: _num(x[key]))
                lines.append(
                    f"| {backend} | {what} | none reaches it; closest: {r['method']} | {r['h']:g}"
                    f" | {r['dt']:g} | {r['ranks']} | {float(r['wall_time_s']):.1f} |"
                    f" {float(r[key]):.3g} |")
            else:
                lines.append(
                    f"| {backend} | {what} | {r['method']} | {r['h']:g} | {r['dt']:g} |"
                    f" {r['ranks']} | {float(r['wall_time_s']):.1f} | {float(r[key]):.3g} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Command line: femgran bench accuracy|stability|speed|aspect


def add_parser(sub, add_scene_args) -> None:
    """Add ``femgran bench`` with its four campaigns to the ``femgran`` sub-parsers."""
    bp = sub.add_parser("bench", help="speed-accuracy, stability and speed campaigns")
    bsub = bp.add_subparsers(dest="campaign", required=True)
    for kind, help_ in (("accuracy", "speed-accuracy grid over methods and resolutions"),
                        ("stability", "stability map over dt, h, stabilisation, widths"),
                        ("speed", "thesis set 1, a = 3, at the thesis resolution to 1.5 s"),
                        ("aspect", "figure 5.4: u_F, h_e/h0 and runout against a, dry")):
        p = bsub.add_parser(kind, help=help_)
        add_scene_args(p, default="set1" if kind in ("speed", "aspect") else None)
        if kind == "aspect":
            p.add_argument("--quick", action="store_true",
                           help="1 cm cells, a = 1, 2, 3, 6, 10 (and 2 frictionless)")
            p.add_argument("--backend", default="fv", choices=("fv", "fem", "all"))
        elif kind != "speed":
            p.add_argument("--quick", action="store_true", help="the small grid (~10 min)")
        else:
            p.add_argument("--backend", default="all", choices=("fv", "fem", "all"))
            p.add_argument("--ranks", type=int, nargs="+", default=[1, 2],
                           help="MPI ranks of the FEM runs (default 1 2)")
        p.add_argument("--out", help="campaign folder (default results/bench/KIND-SCENE)")
        p.add_argument("--only", metavar="REGEX", help="run only specs whose name matches")
        p.add_argument("--list", action="store_true", help="list the runs and exit")
        p.add_argument("--reuse", action="store_true", help="keep runs already done")
        p.add_argument("--timeout", type=float, default=3600.0, help="per run (s)")
        p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    """Run a campaign from the command line; exit status 0 when every run produced a record."""
    if args.campaign == "accuracy":
        specs = accuracy_specs(args.quick)
    elif args.campaign == "stability":
        specs = stability_specs(args.quick)
    elif args.campaign == "aspect":
        specs = aspect_specs(args.quick, args.backend)
    else:
        specs = speed_specs(args.backend, args.ranks)
    if args.only:
        specs = [s for s in specs if re.search(args.only, s.name)]
    if args.list:
        for s in specs:
            print(s.name, " ".join(s.overrides))
        return 0
    from femgran import scenes

    extra = STABILITY_DEFAULTS if args.campaign == "stability" else ()
    scenes.resolve(args.scene, [*CAMPAIGN_DEFAULTS, *extra, *(args.set or [])])  # fail early
    out = Path(args.out or f"results/bench/{args.campaign}-{Path(args.scene).stem}")
    res = campaign(args.campaign, args.scene, specs, out, args.set or [], args.timeout,
                   args.reuse, log=lambda s: print(s, flush=True),
                   argv=["femgran", *sys.argv[1:]])
    if res["table"]:
        print(res["table"])
    print(f"wrote {out}: runs.csv, environment.json, "
          + ", ".join(c["path"].name for c in res["charts"].values()))
    bad = [r for r in res["rows"] if r["status"] in ("crashed", "timeout")]
    return 1 if bad else 0


if __name__ == "__main__":  # the per-run worker: python -m femgran.bench RUN_DIR
    sys.exit(_worker(Path(sys.argv[1])))
