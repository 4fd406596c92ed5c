"""The collisional stress (thesis 2.21–2.24) in the FEM backend against the FV reference.

:mod:`femgran.fem.collisions` writes :meth:`femgran.fv.solver.FVSolver._collisional` on RTCF1 /
DQ0 (μ_c and p_c from the last step's cell gradient, μ_c at the vertices by the mean of the
cells, ∂_j(μ_c ∂_j u_i) as Patankar conductances in the solids' transport, ∂_j(μ_c ∂_i u_j)
and −∇p_c explicit), so on the same grid the two agree to solver tolerance. Set 1 (3 mm beads),
a = 2, x0 = 0.1 m, 2 cm cells, Δt = 2.5 ms, compared every 10 steps.

Measured when these tests were written (``pytest tests/fem/test_fem_collisions.py``):

- dry, Coulomb friction, 120 steps (0.3 s): front 2.9e-10 m, corner pressure 2.1e-8 relative
  (of 1500–2100 Pa), cell velocities 5.4e-9 m/s; μ_c (largest 7.5 Pa s) and p_c (largest 330
  Pa) of the final state cell by cell to 1.3e-8 and 2.5e-8 of their largest values;
- k–ε air, frictionless, 80 steps (0.2 s): front 9e-13 m, corner pressure 7e-12 relative,
  velocities 5e-10 m/s;
- k–ε air with Coulomb friction, 80 steps: front 1.1e-6 m, corner pressure 3.1e-3 relative
  (5 Pa), velocities 3.0e-4 m/s. This is not the collisional stress: without it the same
  comparison gives 2.9e-6 m, 12 Pa (6e-3 relative) and 3.5e-4 m/s. In air the FEM and FV fluid
  steps with friction part at step 5 (laminar too): in the third iteration of step (xi) a face
  whose velocity hovers about zero changes its donor in the FEM and not in the FV (the donor
  mismatch 2.4e-12 against 0, MIXTURE_TOL = 1e-12), so the FEM takes a fourth iteration — a
  discrete event decided at the level of the friction VI's diagonal shift (FEM 1e-9, FV 1e-12),
  after which the two stay apart at this level;
- with collisions off the front at 0.3 s (dry) is 1.9 mm further out, and at 0.2 s (k–ε) 1.5
  mm further out: the collisional stress slows the front by much more than the tolerances.
"""

import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks

from femgran import scenes
from femgran.diagnostics import FRONT_THRESHOLD, front_position
from femgran.fem.solver import FEMSolver
from femgran.fv.solver import FVSolver
from femgran.scene import SceneError

SCENE = ["physics.collisions=true", "initial.aspect_ratio=2", "initial.x0=0.1",
         "geometry.length=0.8", "numerics.fem.h=0.02", "numerics.fv.dx=0.02",
         "numerics.fem.dt=0.0025", "numerics.fv.dt=0.0025"]
DRY = ["physics.fluid=none", *SCENE]
KEPS = ["physics.fluid=k-epsilon", *SCENE]


def _cell_velocity(sol):
    """Cell-centre solid velocity (m/s) of the owned FEM cells, (n, 2)."""
    from dolfinx import fem

    w = fem.Function(fem.functionspace(sol.mesh, ("DQ", 0, (2,))))
    w.interpolate(sol.u)
    return w.x.array.reshape(-1, 2)[: sol._nq]


def _front(sol, scene) -> float:
    return front_position(*sol.deposit_profile(), FRONT_THRESHOLD * scene.h0)


def _compare(overrides, steps):
    """Step both backends; the largest front, corner-pressure (relative) and velocity gaps."""
    s = scenes.get("set1", overrides)
    fe, fv = FEMSolver(s), FVSolver(s)
    i = np.floor(fe._xc[:, 0] / fv.grid.dx).astype(int)
    j = np.floor(fe._xc[:, 1] / fv.grid.dy).astype(int)
    gaps = {"front": 0.0, "p_corner": 0.0, "velocity": 0.0}
    fronts = []
    for n in range(1, steps + 1):
        fe.step()
        fv.step()
        if n % 10:
            continue
        front = _front(fe, s)
        fronts.append(front)
        uc, vc = fv.cell_velocity()
        vel = _cell_velocity(fe)
        gaps["front"] = max(gaps["front"], abs(front - _front(fv, s)))
        gaps["p_corner"] = max(gaps["p_corner"], abs(fe.corner_pressure() - fv.corner_pressure())
                               / fv.corner_pressure())
        gaps["velocity"] = max(gaps["velocity"], np.abs(vel[:, 0] - uc[i, j]).max(),
                               np.abs(vel[:, 1] - vc[i, j]).max())
    return s, fe, fv, (i, j), gaps, np.array(fronts)


@pytest.fixture(scope="module")
def dry():
    return _compare(DRY, 120)


def test_dry_collapse_with_collisions_is_the_fv_one(dry):
    """Dry, Coulomb friction, 0.3 s: front curve to 1e-8 m, corner pressure to 2e-7 relative,
    velocities to 1e-7 m/s (measured 2.9e-10 m, 2.1e-8, 5.4e-9 m/s: the friction VI's diagonal
    shift, as without collisions); μ_c and p_c of the final state cell by cell to 1e-6 of their
    largest values (measured 1.3e-8 and 2.5e-8)."""
    s, fe, fv, (i, j), gaps, _ = dry
    assert gaps["front"] < 1e-8, gaps
    assert gaps["p_corner"] < 2e-7, gaps
    assert gaps["velocity"] < 1e-7, gaps
    ref = fv._collisional(fv.c)
    fe.collisions.update()
    mu = fe.collisions.viscosity.cell.x.array[: fe._nq]
    pc = fe.collisions.pressure.x.array[: fe._nq]
    assert ref["mu"].max() > 1.0 and ref["pc"].max() > 100.0  # μ_c in Pa s, p_c in Pa
    np.testing.assert_allclose(mu, ref["mu"][i, j], rtol=0, atol=1e-6 * ref["mu"].max())
    np.testing.assert_allclose(pc, ref["pc"][i, j], rtol=0, atol=1e-6 * ref["pc"].max())


@pytest.mark.parametrize("friction, tol", [
    # measured 9e-13 m, 7e-12, 5e-10 m/s
    ("false", {"front": 1e-9, "p_corner": 1e-8, "velocity": 1e-8}),
    # measured 1.1e-6 m, 3.1e-3, 3.0e-4 m/s (the FEM/FV fluid-with-friction gap in air, which
    # is there without collisions too: 2.9e-6 m, 6e-3, 3.5e-4 m/s; see the module docstring)
    ("true", {"front": 2e-5, "p_corner": 3e-2, "velocity": 3e-3}),
])
def test_collapse_in_k_epsilon_air_with_collisions_is_the_fv_one(friction, tol):
    """k–ε air with collisions, 0.2 s: front curve, corner pressure and velocities."""
    *_, gaps, _ = _compare(KEPS + [f"physics.friction={friction}"], 80)
    for key, bound in tol.items():
        assert gaps[key] < bound, (key, gaps)


def test_collisions_change_the_answer_and_are_only_built_when_on(dry):
    """Without the collisional stress the front runs 1.9 mm further in 0.3 s (measured), far
    beyond the 1e-8 m the FEM holds the FV to; with it off no collisional form is built."""
    s, fe, *_, fronts = dry
    off = FEMSolver(scenes.get("set1", DRY + ["physics.collisions=false"]))
    assert off.collisions is None and fe.collisions is not None
    gap = 0.0
    for n in range(1, 121):
        off.step()
        if n % 10 == 0:
            gap = max(gap, abs(_front(off, s) - fronts[n // 10 - 1]))
    assert gap > 1e-3


def test_several_species_and_the_tensor_form_with_collisions_are_refused():
    with pytest.raises(SceneError, match="physics.collisions: the collisional stress is"
                       " monodisperse"):
        FEMSolver(scenes.get("set1", DRY + ["initial.split_fraction=0.5"]))
    with pytest.raises(SceneError, match="physics.collisions: the collisional stress runs with"
                       " the thesis's Coulomb projection only"):
        FEMSolver(scenes.get("set1", DRY + ["physics.coulomb=tensor",
                                            "numerics.fem.friction=regularised"]))


@pytest.fixture(scope="module")
def default_scene_runs():
    """The default scene (set 1: a = 3, k–ε air, friction, collisions) at the demo's
    resolution (``femgran demo``: 2 cm cells, Δt = 5 ms for both backends) to rest, run by
    both backends: (scene, FEM result, FV result)."""
    from femgran.cli import DEMO_RESOLUTION
    from femgran.run import run

    s = scenes.resolve("set1", [*DEMO_RESOLUTION, "numerics.fem.dt=0.005",
                                "output.paraview=false", "output.png=false"])
    assert s.physics.collisions and s.physics.fluid == "k-epsilon" and s.physics.friction
    return s, run(s, backend="fem"), run(s, backend="fv")


@pytest.mark.slow
def test_default_scene_to_rest_fem_against_fv(default_scene_runs):
    """Rung 7 on the default scene to rest: front curve within 5 % of h0 and 1 mm, runout and
    u_F within 1 %. Measured (``femgran demo --backend fem`` against ``femgran demo``): front
    curves within 1.1e-4 m, runout 4.689 / 4.688 x0, u_F 1.283 / 1.284 m/s. (At the FEM's
    default Δt = 1 ms both give runout 4.82 x0 and u_F 1.44 m/s, front curves within 5.8e-6 m;
    the FEM comes to rest at 1.20 s, the FV at 1.00 s: the FEM's last cells creep at 1 cm/s for
    longer.)"""
    s, fe, fv = default_scene_runs
    assert fe.status == fv.status == "completed"
    n = min(len(fe.series["t"]), len(fv.series["t"]))
    gap = np.abs(fe.series["x_front"][:n] - fv.series["x_front"][:n])
    assert gap.max() < 0.05 * s.h0 and gap.max() < 1e-3, gap.max()
    for key in ("runout", "front_speed_max"):
        assert fe.summary[key] == pytest.approx(fv.summary[key], rel=1e-2), key


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the FEM comes to rest at 1.55 s after 315 steps, the FV"
                   " is not at rest at t = 2 s (top speed 6-35 cm/s in the deposit from 1.3 s"
                   " on, its front fixed)")
def test_default_scene_comes_to_rest_at_the_fv_time(default_scene_runs):
    """The same time to rest (within 0.03 s) — not met. Measured 2026-12-13 (``femgran run
    set1`` at the demo's resolution, both backends): the FEM comes to rest at 1.55 s after 315
    steps without a halving; the FV holds its front at 0.5688 m from about 1.3 s, but cells of
    its deposit keep moving at 6–35 cm/s up to t = 2 s (kinetic energy 0.011 J/m), so it never
    counts as at rest. Bisected to the trace rule of the Courant test (COURANT_TRACE; one
    commit before it the FV rested at 1.55 s after 315 steps with 440 sub-steps, now 402), which
    only moved the state the creep lands in: the FV's faces without material upwind fall
    freely on the deposit and drive the air, and its packed cells cap the settling of dilute
    cells above them (README, the demo; ``numerics.fv.inflow = "donor"`` lets the FV rest at
    1.95 s, ``tests/fv/test_fv_inflow.py``). Before, the FEM rested at 1.37 s: the outflow
    Courant number of the thinning front sheet crossed 1 two steps apart in the two runs (their
    fronts 1e-4 m apart by then), so their step halvings and the creep of the last cells
    differed."""
    _, fe, fv = default_scene_runs
    rest_fe, rest_fv = fe.summary["time_to_rest"], fv.summary["time_to_rest"]
    assert rest_fe is not None and rest_fv is not None
    assert rest_fe == pytest.approx(rest_fv, abs=0.03)


SCRIPT = textwrap.dedent(
    """
    import json

    import femgran
    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    CASES = {cases!r}


    def measure(overrides, steps):
        s = scenes.get("set1", overrides)
        sol = FEMSolver(s, MPI.COMM_WORLD)
        rows = []
        for n in range(1, steps + 1):
            sol.step()
            if n % 10 == 0:
                x, h = sol.deposit_profile()
                mu = sol.collisions.viscosity.cell.x.array[: sol._nq]
                rows.append({{"t": sol.t, "mass": sol.masses()[0],
                             "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                             "kinetic": sol.kinetic_energy(), "p_corner": sol.corner_pressure(),
                             "mu_max": sol.comm.allreduce(float(mu.max()), op=MPI.MAX)}})
        return rows


    out = {{name: measure(*case) for name, case in CASES.items()}}
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(out))
    """
)


@pytest.mark.mpi
def test_two_ranks_give_the_serial_answer_with_collisions(tmp_path):
    """Dry and k–ε air with collisions and friction, 40 steps each (0.1 s), in air also with
    the donor inflow rule (its held facets, ``tests/fem/test_fem_inflow.py``), dry also with the
    deviatoric collisional shear rate (``physics.collisional_rate``): masses, front,
    energy, corner pressure and the largest μ_c to 1e-8 relative on 2 ranks."""
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    cases = {"dry": (DRY, 40), "k-epsilon": (KEPS, 40),
             "k-epsilon-donor": (KEPS + ["numerics.fem.inflow=donor"], 40),
             "dry-deviatoric": (DRY + ["physics.collisional_rate=deviatoric"], 40)}
    source = SCRIPT.format(cases=cases)
    serial = run_on_ranks(tmp_path, source, "collisions_on_ranks.py", 1)
    parallel = run_on_ranks(tmp_path, source, "collisions_on_ranks.py", 2)
    for name, (_, steps) in cases.items():
        assert len(serial[name]) == len(parallel[name]) == steps // 10
        for a, b in zip(serial[name], parallel[name]):
            for key, value in a.items():
                assert b[key] == pytest.approx(value, rel=1e-8, abs=1e-12), (name, key, a["t"])
        assert serial[name][-1]["mu_max"] > 0.1  # the collisional viscosity is at work
    assert serial["dry-deviatoric"][-1]["mu_max"] != serial["dry"][-1]["mu_max"]  # the option is on


@pytest.mark.slow
@pytest.mark.parametrize("rate, runout", [
    pytest.param("thesis", None, marks=pytest.mark.xfail(
        strict=True, reason="a burst of the resting deposit stops the run at 0.695 s (energy"
        " check), with the donor rule too: the thesis's shear rate counts the expansion of the"
        " dense layer into its own collisional pressure (README, rung 10)")),
    ("deviatoric", 4.78)])
def test_collapse_with_collisional_stress_on_half_centimetre_cells_runs_through(rate, runout):
    """Dry a = 2 column with the collisional stress at 0.5 cm, Δt = 1 ms, donor rule, to 1 s
    (the FV's `tests/fv/test_fv_convergence.py`): measured, the thesis's shear rate bursts at
    0.695 s (the packed rule at 0.652 s); the deviatoric one completes, runout 4.78 x0."""
    from femgran.run import run

    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=true",
                            f"physics.collisional_rate={rate}", "initial.aspect_ratio=2",
                            "initial.x0=0.1", "geometry.length=0.8", "numerics.fem.dt=0.001",
                            "numerics.fem.h=0.005", "time.t_end=1.0", "numerics.fem.inflow=donor",
                            "output.paraview=false", "output.png=false"])
    res = run(s, backend="fem")
    assert res.status == "completed", res.summary["message"]
    assert res.summary["mass_drift_rel"] < 1e-12
    if runout is not None:  # the expected failures are expected to stop, not to land elsewhere
        assert res.summary["runout"] == pytest.approx(runout, abs=0.05)
