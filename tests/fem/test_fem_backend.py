"""The FEM backend behind femgran.run: refused scenes, the run contract, PETSc options per
sub-step, ParaView output and failure detection."""

import json

import pytest

from femgran import scenes
from femgran.fem import solver as fem_solver
from femgran.fem.solver import FEMSolver
from femgran.fv.solver import SolverDiverged
from femgran.run import BACKENDS, run
from femgran.scene import SceneError

DRY = ["physics.fluid=none", "physics.collisions=false", "physics.friction=false"]
SMALL = DRY + ["initial.aspect_ratio=1", "geometry.length=0.4", "numerics.fem.h=0.02",
               "numerics.fem.dt=0.0025", "time.t_end=0.1", "time.output_interval=0.05"]


@pytest.fixture
def no_mesh(monkeypatch):
    """Fail if a mesh is built: unsupported scenes must be refused before."""

    def refuse(*_args, **_kwargs):
        raise AssertionError("a mesh was built for an unsupported scene")

    monkeypatch.setattr(fem_solver, "channel_mesh", refuse)


@pytest.mark.parametrize("name, overrides, message", [
    ("set1", ["physics.fluid=none", "physics.coulomb=tensor",
              "numerics.fem.friction=regularised"],
     "physics.collisions: the collisional stress runs with the thesis's Coulomb projection"),
    ("set1", ["physics.collisions=false", "physics.coulomb=tensor",
              "numerics.fem.friction=regularised"],
     "physics.fluid: 'k-epsilon' runs with the thesis's Coulomb projection only"),
    ("set1", ["physics.collisions=false", "geometry.rotation=10"],
     "geometry.rotation: the fem backend's moving fluid ('k-epsilon')"),
    ("set1", ["physics.fluid=none", "geometry.rotation=10"],
     "geometry.rotation: the fem backend's collisional stress"),
    ("set1", DRY[:2] + ["physics.coulomb=tensor"],
     "physics.coulomb: the fem backend's friction projection is the thesis's"),
    ("set1", DRY + ["physics.rheology=mu_i"], "physics.rheology: 'mu_i'"),
    ("set1", DRY + ["geometry.mesh=tri"], "geometry.mesh: the fem backend's two-point facet"),
    ("set1", DRY + ["geometry.slope=20", "geometry.slope_length=0.3"],
     "geometry.slope: the fem backend's lumped RTCF1 scheme needs rectangular cells"),
    ("unstructured-set1", ["physics.collisions=true", "physics.friction=false"],
     "physics.collisions: the collisional stress does not run in the fem backend on triangles"),
    ("sloped-set1", ["numerics.fem.friction=projection"],
     "numerics.fem.friction: the friction projection acts on the links"),
    ("A1.1", ["physics.collisions=false", "geometry.rotation=10"],
     "geometry.rotation: the fem backend's moving fluid ('k-epsilon')"),
    ("set1", DRY[:2] + ["initial.split_fraction=0.5", "physics.coulomb=tensor",
                        "numerics.fem.friction=regularised"],
     "numerics.fem.friction: several species need the thesis's friction projection"),
    ("A1.1", ["physics.fluid=none", "physics.collisions=true"],
     "physics.collisions: the collisional stress is monodisperse in the fem backend"),
    ("set1", DRY + ["numerics.fem.element=taylor-hood"], "numerics.fem.element"),
    ("set1", DRY + ["boundary.solid_wall=no-slip"], "boundary.solid_wall: 'no-slip'"),
    ("set1", DRY + ["numerics.fem.petsc_options={viscous={ksp_type='cg'}}"],
     "numerics.fem.petsc_options.viscous: unknown sub-step"),
])
def test_unsupported_scenes_are_refused_before_any_mesh(no_mesh, name, overrides, message):
    with pytest.raises(SceneError, match=message.replace("(", r"\(").replace(")", r"\)")):
        FEMSolver(scenes.get(name, overrides))


def test_fem_is_a_registered_backend():
    assert "fem" in BACKENDS


def test_frictionless_scenes_build_no_friction_projection():
    assert FEMSolver(scenes.get("set1", SMALL)).describe()["friction"] == "none"
    fric = FEMSolver(scenes.get("set1", SMALL + ["physics.friction=true"]))
    assert fric.describe()["friction"] == "projection"
    assert fric.friction.vi.snes.getOptionsPrefix() == "femgran_friction_"


def test_run_writes_the_contract_with_a_vtx_series(tmp_path):
    res = run(scenes.get("set1", SMALL), backend="fem", out=tmp_path)
    assert res.status == "completed"
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("backend", "status", "cells", "dofs", "element", "h", "dt", "steps",
                "x_front_final", "front_speed_max", "mass_drift_rel", "c_overshoot_max",
                "wall_time_per_phase_s"):
        assert key in summary, key
    assert summary["backend"] == "fem" and summary["steps"] == 40
    assert summary["cells"] == 20 * 10  # 0.4 m × 0.2 m at 2 cm
    assert summary["dofs"] == (21 * 10 + 20 * 11) + 2 * 200
    assert set(summary["wall_time_per_phase_s"]) >= {"predictor", "pressure", "transport"}
    assert summary["mass_drift_rel"] < 1e-12
    bp = tmp_path / "fields.bp"
    assert bp.is_dir() and any(bp.iterdir())
    for png in ("front.png", "deposit.png", "state.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png


def test_petsc_options_are_set_per_sub_step():
    s = scenes.get("set1", SMALL + [
        "numerics.fem.petsc_options={predictor={ksp_type='gmres'},"
        " femgran_packing_={snes_max_it=7}}"])
    sol = FEMSolver(s)
    assert sol.ksp.getOptionsPrefix() == "femgran_predictor_"
    assert sol.ksp.getType() == "gmres"
    # the packing VI's own reduced-space Newton (femgran.fem.lcp, cached) reads SNES's options
    assert sol.lcp.cached and sol.lcp.snes is None
    assert sol.lcp.ksp.getOptionsPrefix() == "femgran_packing_"
    assert sol.lcp.ksp.getPC().getType() == "lu"
    assert sol.lcp.tolerances[2] == 7
    sol.step()  # and they work
    # another SNES type runs on SNES itself
    s = scenes.get("set1", SMALL + [
        "numerics.fem.petsc_options={packing={snes_type='vinewtonssls'}}"])
    sol = FEMSolver(s)
    assert not sol.lcp.cached and sol.lcp.snes.getType() == "vinewtonssls"
    assert sol.lcp.snes.getOptionsPrefix() == "femgran_packing_"


def test_time_step_far_beyond_the_transport_limit_is_caught():
    """Δt = 40 ms on 2 cm cells (Courant ≈ 2–4) without step halving: stopped within a few
    steps, naming the field (with halvings, tests/fem/test_courant_halving.py)."""
    s = scenes.get("set1", DRY + ["initial.aspect_ratio=2", "geometry.length=0.8",
                                  "numerics.fem.h=0.02", "numerics.fem.dt=0.04",
                                  "numerics.fem.max_halvings=0", "time.output_interval=0.04"])
    sol = FEMSolver(s)
    with pytest.raises(SolverDiverged) as exc:
        for _ in range(20):
            sol.step()
    assert exc.value.step <= 10
    assert exc.value.field in ("c", "u", "p")
    assert "t = " in str(exc.value) and "step" in str(exc.value)


def test_a_diverged_run_keeps_its_output(tmp_path):
    s = scenes.get("set1", DRY + ["initial.aspect_ratio=2", "geometry.length=0.8",
                                  "numerics.fem.h=0.02", "numerics.fem.dt=0.04",
                                  "numerics.fem.max_halvings=0", "time.output_interval=0.04",
                                  "output.png=false"])
    res = run(s, backend="fem", out=tmp_path)
    assert res.status == "diverged"
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "diverged"
    assert (tmp_path / "fields.bp").is_dir()


def test_femgran_run_defaults_to_the_fem_backend(tmp_path, capsys):
    """``femgran run`` without ``--backend`` runs the FEM; a scene the FEM does not model but
    the FV reference does is refused before anything is written, naming ``--backend fv``."""
    from femgran.cli import main

    sets = sum((["--set", s] for s in SMALL), [])
    out = tmp_path / "run"
    assert main(["run", "set1", *sets, "--out", str(out), "--no-progress"]) == 0
    assert json.loads((out / "summary.json").read_text())["backend"] == "fem"
    refused = tmp_path / "refused"
    assert main(["run", "set1", *sets, "--set", "geometry.mesh=tri", "--out", str(refused),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "geometry.mesh: the fem backend's two-point facet" in err
    assert "add --backend fv" in err
    assert not refused.exists()
