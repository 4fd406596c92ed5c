"""The FEM ladder of issue 4 on triangles (RT1 / DG0, the two-point facet mass): rungs 1, 2, 4
and 5 on the unstructured flat channel, what stays refused, and the mesh that follows the column.

Dry, monodisperse, on ``geometry.mesh = "unstructured"`` (gmsh frontal-Delaunay, the column's
outline embedded, :func:`femgran.meshing._conforming_column`). Measured when written (loaded
machine, wall times 2–3× inflated):

- rung 1, packed layer 0.3 × 0.1 m in a 0.3 × 0.2 m box, 2 cm cells (1 cm near the bed and in
  the layer), 0.5 s: frictionless p = γ c* |g| (0.1 − y_circumcentre) to 8e-13, resting speed
  1.5e-13 m/s; tensor form with φ = 26°: p within 2.5e-3, speed 1.6e-8 m/s;
- rung 2, a cloud at c = 0.5 c* falling 0.1 s, 2 cm cells: core velocity within 5.4e-5 of g t
  (tensor form 6.0e-5), sideways 2.4e-5 m/s, mean within 2.8e-4, p = 0;
- rung 4, the frictionless a = 2 column to 0.3 s: u_F/√(2 g h0) = 0.934 at 2 cm, 1.027 at
  1 cm (physics.friction = false); with the tensor form's viscous step at φ = 0 (the
  grain-scale viscosity floor only) 0.903 at 2 cm, 1.035 at 1 cm;
- rung 5 in all of them: mass drift ≤ 2.3e-15, c − c* ≤ 2.2e-16, c ≥ 0.

Repeat: ``PYTHONPATH=$PWD python -m pytest -q -s tests/fem/test_fem_triangles.py``.
"""

import math

import numpy as np
import pytest
from mpi4py import MPI

from femgran import scenes
from femgran.fem.solver import FEMSolver, check_supported
from femgran.run import run
from femgran.scene import SceneError

G = 9.81
TRI = ["physics.fluid=none", "physics.collisions=false", "geometry.mesh=unstructured"]
TENSOR = ["physics.coulomb=tensor", "numerics.fem.friction=regularised"]
FRICTIONLESS = ["physics.friction=false"]


def scene(*extra):
    """Thesis set 1, dry, on unstructured triangles."""
    return scenes.get("set1", TRI + list(extra))


def min_c(sol) -> float:
    return sol.comm.allreduce(float(sol.c.x.array[: sol._nq].min()), op=MPI.MIN)


def bounds_and_mass(sol, c_min=None):
    """Rung 5: mass drift < 1e-8 relative, c <= c*(1 + 1e-3), c >= −1e-8."""
    assert abs(sol.masses()[0] / sol.mass0 - 1.0) < 1e-8
    assert sol.overshoot() <= 1e-3 * sol.c_star
    assert (min_c(sol) if c_min is None else c_min) >= -1e-8


def cell_velocity(sol):
    """Cell-centre (centroid) velocity of the RT1 field (m/s), (owned cells, 2)."""
    from dolfinx import fem

    w = fem.Function(fem.functionspace(sol.mesh, ("DQ", 0, (2,))))
    w.interpolate(sol.u)
    return w.x.array.reshape(-1, 2)[: sol._nq]


@pytest.mark.parametrize("extra, field", [
    (["geometry.mesh=tri"], "geometry.mesh"),  # split squares: coinciding circumcentres
    (["geometry.mesh=quad", "geometry.slope=20", "geometry.slope_length=0.3"],
     "geometry.slope"),
    (["physics.friction=true", "physics.coulomb=thesis", "numerics.fem.friction=projection"],
     "numerics.fem.friction"),
    (["physics.fluid=laminar", *FRICTIONLESS], "physics.fluid"),
    (["physics.collisions=true", *FRICTIONLESS], "physics.collisions"),
    (["geometry.rotation=10", *FRICTIONLESS], "geometry.rotation"),
])
def test_what_the_triangle_path_does_not_model_is_refused_naming_the_field(extra, field):
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=false",
                            "geometry.mesh=unstructured", *extra])
    with pytest.raises(SceneError, match=field.replace(".", r"\.")):
        check_supported(s)


def test_the_unstructured_mesh_follows_the_column_outline():
    """No cell is cut by the initial column: its fractions are c* or 0 and fill it exactly."""
    sol = FEMSolver(scene(*FRICTIONLESS, "initial.aspect_ratio=2", "initial.x0=0.1",
                          "geometry.length=0.4", "numerics.fem.h=0.02"))
    c = sol.c.x.array[: sol._nq]
    assert set(np.unique(c)) <= {0.0, sol.c_star}
    assert sol.masses()[0] == pytest.approx(sol.gamma * sol.c_star * 0.1 * 0.2, rel=1e-12)
    assert sol.simplex and sol.describe()["element"].startswith("rt0-dg0 (RT1")


def layer(*extra):
    """A packed layer 10 cm deep over the whole bed of a 0.3 m × 0.2 m box, 2 cm cells."""
    return scene("initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                 "geometry.height=0.2", "numerics.fem.h=0.02", "numerics.fem.dt=0.0025",
                 "boundary.solid_wall=free-slip", *extra)


@pytest.mark.parametrize("extra, rtol", [
    (FRICTIONLESS, 1e-10),  # exact: the circumcentres' hydrostatics (measured 8e-13)
    (TENSOR, 0.03),  # the rung's tolerance (measured 2.5e-3)
])
def test_rung1_packed_layer_rests_with_hydrostatic_pressure(extra, rtol):
    sol = FEMSolver(layer(*extra))
    for _ in range(200):  # 0.5 s
        sol.step()
    speed = sol.max_speed()
    p = sol.p.x.array[: sol._nq]
    c = sol.c.x.array[: sol._nq]
    packed = c >= 0.99 * sol.c_star
    # the DG0 pressure is the value at the circumcentre, the point of the two-point mass
    exact = sol.c_star * sol.gamma * G * (0.1 - sol.cell_points[:, 1])
    error = np.abs(p[packed] / exact[packed] - 1.0).max()
    print(f"\nlayer: speed {speed:.2e} m/s, p error {error:.2e}")
    assert speed < 1e-3
    n_packed = sol.comm.allreduce(int(packed.sum()), op=MPI.SUM)
    area = sol.comm.allreduce(float(sol.vol.x.array[: sol._nq][packed].sum()), op=MPI.SUM)
    assert area == pytest.approx(0.3 * 0.1, rel=1e-12) and n_packed > 100
    np.testing.assert_allclose(p[packed], exact[packed], rtol=rtol)
    assert np.all(p[~packed] == 0.0)
    bounds_and_mass(sol)


@pytest.mark.parametrize("extra", [FRICTIONLESS, TENSOR])
def test_rung2_unpacked_cloud_falls_freely_without_pressure(extra):
    s = scene("initial.x0=0.2", "initial.h0=0.1", "initial.x_start=0.1", "initial.y_start=0.3",
              "initial.concentration=0.5", "geometry.length=0.4", "geometry.height=0.6",
              "numerics.fem.h=0.02", "numerics.fem.dt=0.0025", "boundary.solid_wall=free-slip",
              *extra)
    sol = FEMSolver(s)
    c_min, p_max = min_c(sol), 0.0
    for _ in range(40):  # 0.1 s: falls 4.9 cm, well above the bed
        sol.step()
        c_min = min(c_min, min_c(sol))
        p_max = max(p_max, sol.comm.allreduce(float(np.abs(sol.p.x.array).max()), op=MPI.MAX))
    vel = cell_velocity(sol)
    c = sol.c.x.array[: sol._nq]
    core = c > 0.9 * 0.5 * sol.c_star  # the donor-cell-diffused edges lag
    assert sol.comm.allreduce(int(core.sum()), op=MPI.SUM) > 30
    print(f"\ncloud: core v_y error {np.abs(vel[core, 1] / (-G * sol.t) - 1).max():.2e},"
          f" v_x {np.abs(vel[core, 0]).max():.2e} m/s")
    np.testing.assert_allclose(vel[core, 1], -G * sol.t, rtol=1e-2)
    # the tangential jumps at the cloud's edges reach the core through the transport
    np.testing.assert_allclose(vel[core, 0], 0.0, atol=1e-3 * G * sol.t)
    mean_v = float((c * vel[:, 1]).sum() / c.sum())
    assert mean_v == pytest.approx(-G * sol.t, rel=1e-2)
    assert p_max == 0.0
    bounds_and_mass(sol, c_min)


def dam_break(*extra):
    """Thesis set 1 dry, a = 2 (x0 = 0.1 m, h0 = 0.2 m), a 0.8 m channel, to 0.3 s."""
    return scene("initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
                 "numerics.fem.dt=0.0025", "time.t_end=0.3", "output.paraview=false",
                 "output.png=false", *extra)


def _front_run(*extra):
    s = dam_break(*extra)
    sol = FEMSolver(s)
    seen = {"c_min": min_c(sol)}
    step = sol.step

    def tracked():
        info = step()
        seen["c_min"] = min(seen["c_min"], min_c(sol))
        return info

    sol.step = tracked
    res = run(s, backend="fem", solver=sol)
    ratio = res.summary["front_speed_max"] / math.sqrt(2 * G * s.h0)
    print(f"\nfront speed {res.summary['front_speed_max']:.3f} m/s, ratio {ratio:.3f}")
    return sol, res, ratio, seen["c_min"]


@pytest.mark.parametrize("extra", [
    ["numerics.fem.h=0.01", *FRICTIONLESS],  # measured 1.027
    pytest.param(["numerics.fem.h=0.01", *TENSOR, "species[0].friction_angle=0",
                  "boundary.solid_wall=free-slip"], marks=pytest.mark.slow),  # 1.035
])
def test_rung4_and_5_frictionless_front_speed_and_conservation(extra):
    """Thesis §5.1.2: without friction u_F ≈ √(2 g h0) = 1.98 m/s within 10 %; rung 5."""
    sol, res, ratio, c_min = _front_run(*extra)
    assert res.status == "completed"
    assert ratio == pytest.approx(1.0, abs=0.10)
    assert res.summary["mass_drift_rel"] < 1e-8
    assert res.summary["c_overshoot_max"] <= 1e-3 * sol.c_star
    assert res.summary["x_front_final"] > 0.4
    bounds_and_mass(sol, c_min)
