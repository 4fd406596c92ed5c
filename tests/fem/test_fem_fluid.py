"""The ambient fluid in the FEM backend (issue 4): rung 1 in water, hindered settling, the FEM
fluid step against the FV fluid step (buoyancy, laminar, k–ε), conservation, the backend
interface, rung 7 (set 4 in water, FEM against FV, slow) and rung 9 (serial against
``mpiexec -n 2``).

The FEM fluid phase (:mod:`femgran.fem.fluid`) is the FV one (:mod:`femgran.fv.fluid`) written
on RTCF1 / DQ0, so on the same grid the two agree to solver tolerance. Measured when these tests
were written (set 4, a = 2, 2 cm cells, Δt = 2.5 ms, 40 steps): frictionless c to 1.7e-12,
p and p0 to 5e-12 relative; with Coulomb friction c to 5e-10 and p to 6e-8 relative (the
friction VI's diagonal shift, as in the dry comparison). Hindered settling: the core slip
matches the drag law to 3e-7 relative.
"""

import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks
from scipy.optimize import brentq

from femgran import scenes
from femgran.closures.drag import drag_function
from femgran.fem.solver import FEMSolver, check_supported
from femgran.fv.solver import PACKING_TOL, FVSolver
from femgran.run import run
from femgran.scene import SceneError

G = 9.81
LAMINAR = ["physics.fluid=laminar", "physics.collisions=false"]
LAYER = ["initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3", "geometry.height=0.2",
         "numerics.fv.dx=0.01", "numerics.fem.h=0.01", "numerics.fem.dt=0.0025",
         "boundary.solid_wall=free-slip"]
DAM = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8", "numerics.fv.dx=0.02",
       "numerics.fem.h=0.02", "numerics.fem.dt=0.0025", "numerics.fv.dt=0.0025",
       "output.paraview=false", "output.png=false"]


def cell_velocities(sol):
    """Cell-centre solid and fluid velocities (m/s) of the owned cells, (n, 2) each."""
    from dolfinx import fem

    W = fem.functionspace(sol.mesh, ("DQ", 0, (2,)))
    out = []
    for field in (sol.u, sol.fluid.u0):
        w = fem.Function(W)
        w.interpolate(field)
        out.append(w.x.array.reshape(-1, 2)[: sol._nq])
    return out


def fv_index(fe, fv):
    """FV cell (i, j) of every owned FEM cell."""
    i = np.floor(fe._xc[:, 0] / fv.grid.dx).astype(int)
    j = np.floor(fe._xc[:, 1] / fv.grid.dy).astype(int)
    return i, j


def test_a_dry_scene_builds_no_fluid_and_the_viscous_rheology_is_refused_in_water():
    dry = FEMSolver(scenes.get("set4", ["physics.fluid=none", "physics.collisions=false",
                                        *LAYER]))
    assert dry.fluid is None
    laminar = FEMSolver(scenes.get("set4", LAMINAR + LAYER))
    assert laminar.fluid is not None and laminar.fluid.turbulence is None
    with pytest.raises(SceneError, match="physics.fluid"):
        check_supported(scenes.get("set4", LAMINAR + ["physics.coulomb=tensor",
                                                      "numerics.fem.friction=regularised"]))


@pytest.mark.parametrize("fluid", ["laminar", "buoyancy"])
def test_rung1_layer_at_rest_in_water(fluid):
    """Water over a packed layer (no-slip fluid walls), 0.5 s: nothing moves (< 1 mm/s, the
    rung; measured 3e-11 m/s), the fluid pressure is hydrostatic and the grains carry their
    reduced weight p = c* (γ − γ0) g (h0 − y) within 3 % (the rung; measured 1.4e-8 with the
    fluid, the joint pressure solve's tolerance, and 1e-12 buoyancy-only, so the test also holds
    1e-6, the FV test's bound). ``buoyancy`` builds no fluid unknowns: the reduced gravity
    alone."""
    sol = FEMSolver(scenes.get("set4", [f"physics.fluid={fluid}", "physics.collisions=false",
                                        *LAYER]))
    assert (sol.fluid is None) == (fluid == "buoyancy")
    peak = 0.0
    for _ in range(200):
        sol.step()
        peak = max(peak, sol.max_speed())
    assert peak < 1e-3
    y = sol._xc[:, 1]
    c = sol.c.x.array[: sol._nq]
    p = sol.p.x.array[: sol._nq]
    packed = c >= 0.99 * sol.c_star
    assert packed.sum() == 300
    reduced = sol.c_star * (2500.0 - 1000.0) * G * (0.1 - y)
    np.testing.assert_allclose(p[packed], reduced[packed], rtol=0.03)
    np.testing.assert_allclose(p[packed], reduced[packed], rtol=1e-6)
    assert np.all(p[~packed] == 0.0)
    if fluid == "laminar":
        head = sol.fluid.p0.x.array[: sol._nq] + 1000.0 * G * y  # constant if hydrostatic
        assert np.ptp(head) <= 1e-6 * 1000.0 * G * 0.2
        assert np.abs(sol.fluid.u0.x.array).max() / 0.01 < 1e-6  # fluid fluxes per 1 cm face
    assert abs(sol.masses()[0] / sol.mass0 - 1) < 1e-12


def test_dilute_suspension_settles_at_the_hindered_terminal_slip():
    """The FV test of the same name (tests/fv/test_fv_fluid.py) on the FEM backend: c = 0.05
    of 0.2 mm grains in water (set 6) settles at the slip w where the drag balances the
    reduced weight, K(c, c0, w) w = c c0 (γ − γ0) g, the grains at −c0 w and the displaced
    fluid at c w (closed box). Friction off: it plays no part in the uniform core (the FV test
    loads it by the packing pressure only, which the FEM backend has no switch for).
    Measured: slip within 3e-7 of w, v within 4e-5 of −c0 w, v0 within 7e-4 of c w."""
    c = 0.05
    s = scenes.get("set6", LAMINAR + [
        "initial.x0=0.1", "initial.h0=0.3", f"initial.concentration={c / 0.6}",
        "geometry.length=0.1", "geometry.height=0.4", "numerics.fem.h=0.01",
        "numerics.fem.dt=0.0025", "boundary.solid_wall=free-slip", "physics.friction=false"])
    sp_, fl = s.species[0], s.fluid
    reduced = c * (1 - c) * (sp_.density - fl.density) * G
    w = brentq(lambda x: drag_function(c, 1 - c, x, sp_.diameter, fl.density, fl.viscosity) * x
               - reduced, 1e-12, 1.0, xtol=1e-16, rtol=1e-14)
    sol = FEMSolver(s)
    for _ in range(80):  # 0.2 s
        sol.step()
    vel, vel0 = cell_velocities(sol)
    xc = sol._xc
    core = (xc[:, 0] > 0.02) & (xc[:, 0] < 0.08) & (xc[:, 1] > 0.12) & (xc[:, 1] < 0.22)
    assert core.sum() == 60
    np.testing.assert_allclose(sol.c.x.array[: sol._nq][core], c, rtol=1e-9)
    slip = (vel0[:, 1] - vel[:, 1])[core]
    assert slip.mean() == pytest.approx(w, rel=1e-5)
    assert np.ptp(slip) < 1e-6 * w
    assert vel[core, 1].mean() == pytest.approx(-(1 - c) * w, rel=1e-3)
    assert vel0[core, 1].mean() == pytest.approx(c * w, rel=1e-2)


@pytest.mark.parametrize("fluid", ["laminar", "buoyancy"])
@pytest.mark.parametrize("friction, atol", [
    (["physics.friction=false"], 1e-10),  # measured 1.7e-12 (c), 5e-12 (p, p0)
    ([], 1e-8),  # measured 5e-10 (c), 6e-8 relative (p): the friction VI's shift, 1e-9
])
def test_the_fem_fluid_step_is_the_fv_fluid_step(fluid, friction, atol):
    """Set 4 in water, a = 2, 2 cm cells: the same state after 30 steps, cell by cell (c, p,
    p0, kinetic energy with the fluid's) and the same iteration counts and frozen faces.
    Buoyancy only (measured: c to 1e-12 frictionless, 5e-10 with friction; p to 2e-12 and
    3e-8 relative) is the dry scheme with the reduced gravity in both backends."""
    s = scenes.get("set4", [f"physics.fluid={fluid}", "physics.collisions=false", *DAM,
                            *friction])
    fe, fv = FEMSolver(s), FVSolver(s)
    for _ in range(30):
        a, b = fe.step(), fv.step()
        assert (a.iterations, a.frozen_faces) == (b.iterations, b.frozen_faces)
    i, j = fv_index(fe, fv)
    c, p = fe.c.x.array[: fe._nq], fe.p.x.array[: fe._nq]
    np.testing.assert_allclose(c, fv.c[i, j], rtol=0, atol=atol)
    np.testing.assert_allclose(p, fv.p[i, j], rtol=0, atol=100 * atol * fv.p.max())
    assert (fe.fluid is None) == (fv.fluid is None) == (fluid == "buoyancy")
    if fe.fluid is not None:
        p0 = fe.fluid.p0.x.array[: fe._nq]
        np.testing.assert_allclose(p0, fv.fluid.p0[i, j], rtol=0,
                                   atol=10 * atol * np.abs(fv.fluid.p0).max())
    assert fe.potential_energy() == pytest.approx(fv.potential_energy(), rel=100 * atol)
    assert fe.kinetic_energy() == pytest.approx(fv.kinetic_energy(), rel=100 * atol)
    assert fe.max_speed() > 0.1  # it is collapsing


def test_dam_break_in_water_conserves_solid_and_mixture_volume():
    """Every step: solid mass to round-off, c <= c*, and the mixture constraint
    Σ_e [(1 − c̄) U0 + ĉ U]_e = 0 after the transport to the pressure solver's tolerance."""
    sol = FEMSolver(scenes.get("set4", LAMINAR + DAM))
    moved = 0.0
    for _ in range(60):
        sol.step()
        assert abs(sol.masses()[0] / sol.mass0 - 1) < 1e-12
        assert sol.overshoot() <= 1e-9 * sol.c_star
        assert sol.fluid.mixture_residual <= PACKING_TOL
        moved = max(moved, sol.max_speed())
    assert moved > 0.1


def test_backend_interface_with_a_fluid(tmp_path):
    s = scenes.get("set4", LAMINAR + DAM + ["time.t_end=0.05", "time.output_interval=0.025",
                                            "output.paraview=true"])
    res = run(s, backend="fem", out=tmp_path)
    assert res.status == "completed"
    dry = FEMSolver(scenes.get("set4", ["physics.fluid=none", "physics.collisions=false",
                                        *DAM]))
    nv = dry.V.dofmap.index_map.size_global
    assert res.summary["dofs"] == dry.describe()["dofs"] + nv + res.summary["cells"]
    assert res.summary["fluid"] == "laminar"
    assert res.summary["froude"] is not None
    assert (tmp_path / "fields.bp").is_dir()


@pytest.mark.slow
@pytest.mark.parametrize("fluid", ["laminar", "k-epsilon"])
def test_rung7_set4_in_water_fem_against_fv(fluid):
    """Set 4 (3 mm beads in water), a = 2, 2 cm cells on a 0.8 m channel, 2 s: front curve
    within 5 % of h0 at all times, runout and u_F within 10 % (the rung); the same scheme on
    the same grid, so the test also holds them to 1e-6 m and 1e-6. Measured (laminar): front
    curves within 1.4e-9 m, runout 2.48 x0 within 6e-12, u_F 0.518 m/s within 6e-10, both at
    rest at 1.70 s after 690 steps; (k–ε) front curves within 1.6e-8 m, runout 2.44 x0 within
    3e-8, u_F 0.509 m/s within 2e-8, both at rest at 1.45 s after 590 steps (the friction VI's
    shift, amplified by the turbulence's feedback on the fluid's viscosity)."""
    s = scenes.get("set4", [f"physics.fluid={fluid}", "physics.collisions=false", *DAM,
                            "time.t_end=2.0"])
    fe, fv = run(s, backend="fem"), run(s, backend="fv")
    assert fe.status == fv.status == "completed"
    n = min(len(fe.series["t"]), len(fv.series["t"]))
    gap = np.abs(fe.series["x_front"][:n] - fv.series["x_front"][:n])
    assert gap.max() < 0.05 * s.h0, gap
    for key in ("runout", "front_speed_max"):
        assert fe.summary[key] == pytest.approx(fv.summary[key], rel=0.10), key
    assert gap.max() < 1e-6
    for key in ("runout", "front_speed_max"):
        assert fe.summary[key] == pytest.approx(fv.summary[key], rel=1e-6), key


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
        s = scenes.get("set4", overrides)
        sol = FEMSolver(s, MPI.COMM_WORLD)
        rows = []
        for n in range(1, steps + 1):
            sol.step()
            if n % 10 == 0:
                x, h = sol.deposit_profile()
                p0 = sol.fluid.p0.x.array[: sol._nq]
                row = {{"t": sol.t, "mass": sol.masses()[0],
                       "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                       "kinetic": sol.kinetic_energy(), "p_corner": sol.corner_pressure(),
                       "p0_max": sol.comm.allreduce(float(p0.max()), op=MPI.MAX)}}
                tb = sol.fluid.turbulence
                if tb is not None:
                    row["k_max"] = sol.comm.allreduce(float(tb.k.x.array[: sol._nq].max()),
                                                      op=MPI.MAX)
                rows.append(row)
        return rows


    out = {{name: measure(*case) for name, case in CASES.items()}}
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(out))
    """
)


@pytest.mark.mpi
def test_rung9_two_ranks_give_the_serial_answer_in_water(tmp_path):
    """Set 4 in water with friction, laminar and k–ε, 40 steps each (0.1 s): the front
    to 1e-4 m (the rung; measured: equal) and masses, energies, pressures and k to 1e-8
    relative (measured 2e-15 to 2e-12)."""
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    cases = {"laminar": (LAMINAR + DAM, 40), "k-epsilon": (KEPS + DAM, 40)}
    source = SCRIPT.format(cases=cases)
    serial = run_on_ranks(tmp_path, source, "fluid_on_ranks.py", 1)
    parallel = run_on_ranks(tmp_path, source, "fluid_on_ranks.py", 2)
    for name, (_, steps) in cases.items():
        assert len(serial[name]) == len(parallel[name]) == steps // 10
        for a, b in zip(serial[name], parallel[name]):
            assert abs(a["front"] - b["front"]) < 1e-4
            for key, value in a.items():
                assert b[key] == pytest.approx(value, rel=1e-8, abs=1e-12), (name, key, a["t"])
        assert serial[name][-1]["front"] > 0.1  # the front has left the column


# -- k–ε (thesis 2.14–2.16) ------------------------------------------------------------------

KEPS = ["physics.fluid=k-epsilon", "physics.collisions=false"]


def test_the_fem_k_epsilon_step_is_the_fv_one():
    """Set 4, a = 2, 2 cm cells, frictionless, k–ε: after 40 steps c, p0, k and ε agree with
    the FV reference cell by cell (measured: c 1.5e-12, p0 5e-12, k 7e-12 and ε 7e-12 of
    their largest values), and the collapse has produced turbulence (k_max 0.06 m²/s²)."""
    s = scenes.get("set4", KEPS + DAM + ["physics.friction=false"])
    fe, fv = FEMSolver(s), FVSolver(s)
    for _ in range(40):
        fe.step()
        fv.step()
    i, j = fv_index(fe, fv)
    nq = fe._nq
    tb, tv = fe.fluid.turbulence, fv.fluid.turbulence
    np.testing.assert_allclose(fe.c.x.array[:nq], fv.c[i, j], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fe.fluid.p0.x.array[:nq], fv.fluid.p0[i, j], rtol=0,
                               atol=1e-10 * np.abs(fv.fluid.p0).max())
    np.testing.assert_allclose(tb.k.x.array[:nq], tv.k[i, j], rtol=0, atol=1e-10 * tv.k.max())
    np.testing.assert_allclose(tb.epsilon.x.array[:nq], tv.epsilon[i, j], rtol=0,
                               atol=1e-10 * tv.epsilon.max())
    assert tv.k.max() > 0.01


def test_homogeneous_turbulence_decays_as_the_k_epsilon_ode():
    """The FV test of the same name on the FEM backend: uniform k, ε over a resting layer, no
    production, so dk/dt = −ε, dε/dt = −c2ε ε²/k, k = k0 (1 + (c2ε − 1) ε0 t/k0)^(−1/(c2ε − 1));
    the walls (k = ε = 0) reach a few millimetres in 0.25 s."""
    sol = FEMSolver(scenes.get("set4", KEPS + LAYER))
    tb = sol.fluid.turbulence
    k0, e0 = 1e-4, 1e-5
    tb.k.x.array[:], tb.epsilon.x.array[:] = k0, e0
    for _ in range(100):
        sol.step()
    assert sol.max_speed() < 1e-6
    c2 = tb.constants.c2_eps
    base = 1 + (c2 - 1) * sol.t * e0 / k0
    x, y = sol._xc[:, 0], sol._xc[:, 1]
    inner = (x > 0.05) & (x < 0.25) & (y > 0.03) & (y < 0.17)
    k, e = tb.k.x.array[: sol._nq], tb.epsilon.x.array[: sol._nq]
    np.testing.assert_allclose(k[inner], k0 * base ** (-1 / (c2 - 1)), rtol=1e-3)
    np.testing.assert_allclose(e[inner], e0 * base ** (-c2 / (c2 - 1)), rtol=1e-3)
    wall = (x < 0.01) & (np.abs(y - 0.105) < 0.006)
    middle = (np.abs(x - 0.155) < 0.006) & (np.abs(y - 0.105) < 0.006)
    assert k[wall].max() < 0.8 * k[middle].min()  # the wall cells lose k to the wall


def test_dam_break_with_k_epsilon_runs_and_conserves(tmp_path):
    s = scenes.get("set4", KEPS + DAM + ["time.t_end=0.25", "time.output_interval=0.125",
                                         "output.paraview=true"])
    sol = FEMSolver(s)
    res = run(s, backend="fem", out=tmp_path, solver=sol)
    assert res.status == "completed" and res.summary["steps_not_converged"] == 0
    assert res.summary["mass_drift_rel"] < 1e-12 and res.summary["c_overshoot_max"] <= 0.0
    tb = sol.fluid.turbulence
    k, e = tb.k.x.array, tb.epsilon.x.array
    assert np.all(k >= 0) and np.all(e >= 0)
    assert np.all(np.isfinite(tb.eddy_viscosity(sol.c.x.array)))
    assert k.max() > 1e3 * 1e-6  # produced, not the seed
    # u, c, p of the solid; u0, p0 of the fluid; k, ε
    assert res.summary["dofs"] == (2 * sol.V.dofmap.index_map.size_global
                                   + 5 * res.summary["cells"])
    assert "turbulence" in res.summary["wall_time_per_phase_s"]
    assert (tmp_path / "fields.bp").is_dir()
