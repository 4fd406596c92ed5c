"""The ``femgran`` command line: list | show | validate | advise | mesh | demo | run | bench.

Every command validates its scene first and stops with the validation message (exit status 2)
before any mesh is built or file written. Only MPI rank 0 prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from femgran import scenes
from femgran.checkpoint import CheckpointError
from femgran.scene import Scene, SceneError

__all__ = ["main"]


def _rank() -> int:
    if "mpi4py" not in sys.modules:
        return 0
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank


def _size() -> int:
    if "mpi4py" not in sys.modules:
        return 1
    from mpi4py import MPI

    return MPI.COMM_WORLD.size


def _say(*args, **kwargs) -> None:
    if _rank() == 0:
        print(*args, **kwargs, flush=True)


def _scene(args) -> Scene:
    return scenes.resolve(args.scene, args.set or [])


def _add_scene_args(
    p: argparse.ArgumentParser, default: str | None = None, optional: bool = False
) -> None:
    if optional:  # femgran run --resume OUT takes the scene of OUT
        p.add_argument(
            "scene",
            nargs="?",
            help="packaged scene name (femgran list) or a TOML file (not with --resume)",
        )
    elif default is None:
        p.add_argument("scene", help="packaged scene name (femgran list) or a TOML file")
    else:
        p.add_argument("scene", nargs="?", default=default, help=f"scene (default {default})")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scene value, e.g. --set initial.aspect_ratio=2 (repeatable)",
    )


def cmd_list(args) -> int:
    """Print the packaged scenes with their one-line descriptions."""
    for name in scenes.names():
        s = scenes.get(name)
        _say(f"{name:<20} {s.description}")
    return 0


def describe_scene(s: Scene) -> str:
    """Derived quantities of a scene, for people (``femgran show``)."""
    from femgran.initial import effective_species, percent_small

    g = s.geometry
    fv = s.numerics.fv
    nx, ny = round(g.length / fv.dx), round(g.height / fv.dx)
    lines = [
        f"# {s.name}: {s.description}",
        f"# column x0 = {s.x0:g} m, h0 = {s.h0:g} m, a = {s.aspect_ratio:g}; channel"
        f" {g.length:g} m x {g.height:g} m" + (f", {g.slope:g} deg reach" if g.slope else "")
        + (f", rotated {g.rotation:g} deg with its gravity (lab frame)" if g.rotation else ""),
        f"# reduced gravity g' = {s.reduced_gravity:.4g} m/s^2; fluid model: {s.physics.fluid}",
        f"# simulated species: {', '.join(sp.name for sp in effective_species(s))}",
        f"# FV grid {nx} x {ny} = {nx * ny} cells (dx = {fv.dx:g} m, dt = {fv.dt:g} s)",
        f"# FEM {g.mesh} mesh, h = {s.numerics.fem.h:g} m, dt = {s.numerics.fem.dt:g} s",
    ]
    ps = percent_small(s)
    if ps is not None:
        lines.append(f"# initial % small (table 3.3 definition) = {ps:.1f} %")
    return "\n".join(lines)


def cmd_show(args) -> int:
    """Print a scene as resolved TOML, headed by its derived quantities."""
    s = _scene(args)
    _say(describe_scene(s))
    _say(s.to_toml())
    return 0


def cmd_validate(args) -> int:
    """Validate a scene file; exit status 0 when valid."""
    s = _scene(args)
    _say(f"{args.scene}: valid ({s.name}, {len(s.species)} species, fluid {s.physics.fluid})")
    return 0


def cmd_advise(args) -> int:
    """Dimensionless groups, the terms the scene switches on, and the smallest advised model."""
    from femgran.model import active_terms, advise, groups

    s = _scene(args)
    _say(f"# {s.name}: {s.description}")
    gr = groups(s)
    for key, value in gr.items():
        if key == "species":
            for sp in value:
                items = ", ".join(f"{k} = {v:.3g}" for k, v in sp.items() if k != "name")
                _say(f"{sp['name']}: {items}")
        else:
            _say(f"{key} = {value:.4g}")
    _say("terms:")
    for term in active_terms(s):
        _say(f"  [{'x' if term.active else ' '}] {term.label} ({term.equation})")
    adv = advise(s)
    _say(
        f"advice: --set physics.fluid={adv.fluid} --set physics.collisions="
        f"{str(adv.collisions).lower()} --set physics.coulomb={adv.coulomb}"
    )
    for reason in adv.reasons:
        _say(f"  - {reason}")
    return 0


def cmd_mesh(args) -> int:
    """Build the scene's FEM mesh, write it with its tags for ParaView and report its quality."""
    from femgran import meshing

    s = _scene(args)
    out = Path(args.out or f"results/mesh-{s.name}")
    spec = meshing.channel_spec(s)
    if _rank() == 0:
        out.mkdir(parents=True, exist_ok=True)
    md = meshing.create_mesh(spec, msh_path=out / "channel.msh")
    path = meshing.write_mesh(md, out / "channel.xdmf")
    report = meshing.mesh_report(md.mesh)
    _say(meshing.describe(report))
    _say(f"wrote {path} and {out / 'channel.msh'}")
    if _rank() == 0:
        (out / "mesh.json").write_text(json.dumps(report, indent=2))
    return 0


#: The demo's resolution, applied before the user's ``--set``: 2 cm cells and 5 ms steps, at which
#: both backends bring the default scene to rest in about a minute on one core (``make demo``).
DEMO_RESOLUTION = ("numerics.fv.dx=0.02", "numerics.fv.dt=0.005", "numerics.fem.h=0.02",
                   "numerics.fem.dt=0.005")


def cmd_demo(args) -> int:
    """The default scene: its initial state (mesh, c, ParaView, PNG), then the collapse to rest."""
    from femgran.demo import initial_state

    s = scenes.resolve(args.scene, [*DEMO_RESOLUTION, *(args.set or [])])
    out = Path(args.out)
    if not args.initial_only and args.backend == "fv" and _size() > 1:
        _say("femgran demo: the fv backend is serial; under mpiexec use --backend fem or"
             " --initial-only", file=sys.stderr)
        return 2
    if not args.initial_only:  # refuse what the backend does not model before writing anything
        import importlib

        if args.backend not in ("fv", "fem"):
            _say(f"femgran demo: --backend must be fv or fem, got {args.backend!r}",
                 file=sys.stderr)
            return 2
        importlib.import_module(f"femgran.{args.backend}.solver").check_supported(s)
    paths = initial_state(s, out)
    _say(describe_scene(s))
    for label, p in paths.items():
        _say(f"{label:<10} {p}")
    if args.initial_only:
        return 0
    from femgran.run import run

    _say(f"collapse with the {args.backend} backend until rest or t = {s.time.t_end:g} s:")
    result = run(s, backend=args.backend, out=out / "collapse", progress=_rank() == 0)
    return _report_run(result, out / "collapse")


def cmd_run(args) -> int:
    """Simulate a scene; exit status 1 when the run did not complete."""
    from femgran.run import resume, run

    progress = not args.no_progress and _rank() == 0
    if args.resume is not None:
        given = (("a scene", args.scene), ("--backend", args.backend), ("--out", args.out))
        extra = [name for name, value in given if value is not None]
        if extra:
            raise CheckpointError(
                f"--resume: takes the scene, backend and folder of the run in {args.resume};"
                f" drop {', '.join(extra)}"
            )
        out = Path(args.resume)
        return _report_run(resume(out, args.set or [], progress=progress), out)
    if args.scene is None:
        raise SceneError(["scene: give a packaged scene name or a TOML file (or --resume OUT)"])
    backend = args.backend or "fem"
    s = _scene(args)
    if args.backend is None:
        _default_backend_models(s)
    out = Path(args.out or f"results/{s.name}-{backend}")
    return _report_run(run(s, backend=backend, out=out, progress=progress), out)


def _default_backend_models(scene) -> None:
    """Refuse a scene the default (FEM) backend does not model, before anything is written.

    The error names ``--backend fv`` when the FV reference models the scene (serial runs).
    """
    from femgran.fem.solver import check_supported
    from femgran.fv.solver import check_supported as fv_supported

    try:
        check_supported(scene)
    except SceneError as err:
        try:
            fv_supported(scene)
        except SceneError:
            raise err from None
        if _size() > 1:
            raise err from None
        raise SceneError(
            [*err.errors, "--backend: the default (fem) does not model this scene; the FV"
             " reference does: add --backend fv"]
        ) from None


def _seconds(t: float | None) -> str:
    return "not at rest" if t is None else f"{t:.3g} s"


def _report_run(result, out: Path) -> int:
    sm = result.summary
    _say(f"{sm['status']}: {sm['message']}")
    _say(
        f"x_F = {sm['x_front_final']:.4g} m, runout (x_inf - x0)/x0 = {sm['runout']:.3g},"
        f" u_F = {sm['front_speed_max']:.3g} m/s, h_e/h0 = {sm['h_e_over_h0']:.3g},"
        f" time to rest = {_seconds(sm['time_to_rest'])}"
    )
    _say(
        f"{sm['cells']} cells, {sm['steps']} steps in {sm['wall_time_s']:.1f} s;"
        f" mass drift {sm['mass_drift_rel']:.1e}, max(c - c*) = {sm['c_overshoot_max']:.2e}"
    )
    written = ["summary.json", "timeseries.csv"]
    if (out / "fields.pvd").is_file():
        bp = ", fields.bp" if (out / "fields.bp").exists() else ""
        written.append(f"ParaView fields (fields.pvd{bp})")
    if any(out.glob("*.png")):
        written.append("PNGs")
    _say(f"wrote {out}: {', '.join(written)}")
    return 0 if result.status == "completed" else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``femgran`` command."""
    p = argparse.ArgumentParser(
        prog="femgran",
        description="Dense heterogeneous granular flows: FEniCSx FEM and a finite-volume"
        " reference.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("list", help="packaged scenes")
    sp.set_defaults(func=cmd_list)
    sp = sub.add_parser("show", help="a scene as resolved TOML with derived quantities")
    _add_scene_args(sp)
    sp.set_defaults(func=cmd_show)
    sp = sub.add_parser("validate", help="validate a scene file")
    _add_scene_args(sp)
    sp.set_defaults(func=cmd_validate)
    sp = sub.add_parser("advise", help="dimensionless groups and the smallest advised model")
    _add_scene_args(sp)
    sp.set_defaults(func=cmd_advise)
    sp = sub.add_parser("mesh", help="write the scene's mesh with tags for ParaView")
    _add_scene_args(sp)
    sp.add_argument("--out", help="output folder (default results/mesh-NAME)")
    sp.set_defaults(func=cmd_mesh)
    sp = sub.add_parser(
        "demo", help="the default scene at 2 cm: initial state, then the collapse to rest"
    )
    _add_scene_args(sp, default=scenes.DEFAULT)
    sp.add_argument("--out", default="results/demo", help="output folder")
    sp.add_argument("--backend", default="fem", help="fem (default) or fv (the FV reference)")
    sp.add_argument(
        "--initial-only", action="store_true", help="write the initial state only (no run)"
    )
    sp.set_defaults(func=cmd_demo)
    sp = sub.add_parser("run", help="simulate a scene")
    _add_scene_args(sp, optional=True)
    sp.add_argument("--backend", help="fem (default) or fv (the finite-volume reference)")
    sp.add_argument("--out", help="output folder (default results/NAME-BACKEND)")
    sp.add_argument("--no-progress", action="store_true", help="no progress bar")
    sp.add_argument(
        "--resume",
        metavar="OUT",
        help="continue the run in OUT from its checkpoint (output.checkpoint_interval);"
        " --set time.t_end=... extends it",
    )
    sp.set_defaults(func=cmd_run)
    from femgran.bench import add_parser as add_bench_parser

    add_bench_parser(sub, _add_scene_args)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``femgran`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # e.g. `femgran show set1 | head`: the reader left, not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (SceneError, CheckpointError) as exc:
        if _rank() == 0:
            print(f"femgran: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
