"""The FEM ladder of issue 4, first rungs: statics, free fall, the frictionless front, and
conservation and bounds in every run (rung 5). Dry, monodisperse, frictionless scenes on the
structured quadrilateral channel (RTCF1 / DQ0).

Measured when these tests were written (h = 1 cm, Δt = 2.5 ms): hydrostatic pressure to
1.6e-10, resting speed 4e-12 m/s, free fall within 8e-4 of g t, mass drift 3e-15.
"""

import math

import numpy as np
import pytest
from _rungs import bounds_and_mass, track_min_c
from mpi4py import MPI

from femgran import scenes
from femgran.fem.solver import FEMSolver
from femgran.run import run

G = 9.81
DRY = ["physics.fluid=none", "physics.collisions=false"]
FRICTIONLESS = "physics.friction=false"


def scene(*extra):
    """Thesis set 1, dry; frictionless unless ``extra`` says otherwise."""
    return scenes.get("set1", DRY + [FRICTIONLESS] + list(extra))


def layer(*extra):
    """A packed layer 10 cm deep over the whole bed of a 0.3 m × 0.2 m box, 1 cm cells."""
    return scene("initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                 "geometry.height=0.2", "numerics.fem.h=0.01", "numerics.fem.dt=0.0025",
                 "boundary.solid_wall=free-slip", *extra)


def cell_velocity(sol):
    """Cell-centre velocity (m/s), (owned cells, 2)."""
    from dolfinx import fem

    W = fem.functionspace(sol.mesh, ("DQ", 0, (2,)))
    w = fem.Function(W)
    w.interpolate(sol.u)
    return w.x.array.reshape(-1, 2)[: sol._nq]


@pytest.mark.parametrize("frictionless", [
    [],  # physics.friction = false
    ["physics.friction=true", "species[0].friction_angle=0"],  # friction on, tan φ = 0
])
def test_rung1_packed_layer_rests_with_hydrostatic_pressure(frictionless):
    sol = FEMSolver(layer(*frictionless))
    for _ in range(200):  # 0.5 s
        sol.step()
    assert sol.max_speed() < 1e-3
    y = sol._xc[:, 1]
    p = sol.p.x.array[: sol._nq]
    c = sol.c.x.array[: sol._nq]
    packed = c >= 0.99 * sol.c_star
    exact = sol.c_star * sol.gamma * G * (0.1 - y)
    assert packed.sum() == 300  # the 30 × 10 cells of the layer
    np.testing.assert_allclose(p[packed], exact[packed], rtol=0.03)  # the rung's tolerance
    np.testing.assert_allclose(p[packed], exact[packed], rtol=1e-8)  # per-side weights: exact
    assert np.all(p[~packed] == 0.0)
    bounds_and_mass(sol)


def test_rung2_unpacked_cloud_falls_freely_without_pressure():
    s = scene("initial.x0=0.2", "initial.h0=0.1", "initial.x_start=0.1", "initial.y_start=0.3",
              "initial.concentration=0.5", "geometry.length=0.4", "geometry.height=0.6",
              "numerics.fem.h=0.01", "numerics.fem.dt=0.0025", "boundary.solid_wall=free-slip")
    sol = FEMSolver(s)
    seen = track_min_c(sol)
    p_max = 0.0
    for _ in range(40):  # 0.1 s: falls 4.9 cm, well above the bed
        sol.step()
        p_max = max(p_max, sol.comm.allreduce(float(np.abs(sol.p.x.array).max()), op=MPI.MAX))
    vel = cell_velocity(sol)
    c = sol.c.x.array[: sol._nq]
    core = c > 0.9 * 0.5 * sol.c_star  # the donor-cell-diffused edges lag
    assert core.sum() > 50
    np.testing.assert_allclose(vel[core, 1], -G * sol.t, rtol=1e-2)
    np.testing.assert_allclose(vel[core, 0], 0.0, atol=1e-9)
    mean_v = float((c * vel[:, 1]).sum() / c.sum())
    assert mean_v == pytest.approx(-G * sol.t, rel=1e-2)
    assert p_max == 0.0
    bounds_and_mass(sol, seen["c_min"])


def dam_break(*extra):
    """Thesis set 1 dry and frictionless, a = 2 (x0 = 0.1 m, h0 = 0.2 m), a 0.8 m channel."""
    return scene("initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
                 "numerics.fem.h=0.01", "numerics.fem.dt=0.0025", "time.t_end=0.3",
                 "output.paraview=false", "output.png=false", *extra)


@pytest.fixture(scope="module")
def frictionless_run():
    s = dam_break()
    sol = FEMSolver(s)
    seen = track_min_c(sol)
    res = run(s, backend="fem", solver=sol)
    return s, sol, res, seen


def test_rung4_frictionless_front_speed_is_free_fall_speed(frictionless_run):
    """Thesis §5.1.2: without friction u_F ≈ √(2 g h0) = 1.98 m/s, within 10 %."""
    s, _, res, _ = frictionless_run
    assert res.status == "completed"
    ratio = res.summary["front_speed_max"] / math.sqrt(2 * G * s.h0)
    assert ratio == pytest.approx(1.0, abs=0.10)


def test_rung5_dam_break_conserves_mass_and_keeps_bounds(frictionless_run):
    _, sol, res, seen = frictionless_run
    assert res.summary["mass_drift_rel"] < 1e-8
    assert res.summary["c_overshoot_max"] <= 1e-3 * sol.c_star
    bounds_and_mass(sol, seen["c_min"])
    # the column spreads: the front left the column and the kinetic energy is finite
    assert res.summary["x_front_final"] > 0.4
    assert np.all(np.isfinite(res.series["kinetic_energy"]))
