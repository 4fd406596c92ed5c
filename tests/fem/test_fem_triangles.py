"""The FEM ladder of issue 4 on triangles (RT1 / DG0, the two-point facet mass): rungs 1, 2, 4,
5 and 9 on the unstructured flat channel, rung 3 on the sloped one, what stays refused, and the
mesh that follows the column.

Dry, monodisperse, on ``geometry.mesh = "unstructured"`` (gmsh frontal-Delaunay, the column's
outline embedded, :func:`femgran.meshing._conforming_column`). Measured when written (loaded
machine, wall times 2–3× inflated):

- rung 1, packed layer 0.3 × 0.1 m in a 0.3 × 0.2 m box, 2 cm cells (1 cm near the bed and in
  the layer), 0.5 s: frictionless p = γ c* |g| (0.1 − y_circumcentre) to 8e-13, resting speed
  1.5e-13 m/s; tensor form with φ = 26°: p within 2.5e-3, speed 1.6e-8 m/s;
- rung 2, a cloud at c = 0.5 c* falling 0.1 s, 2 cm cells: core velocity within 5.4e-5 of g t
  (tensor form 1.3e-4: the bed's Coulomb term is loaded by the weight in the column bins, the
  cloud's included), sideways 2.4e-5 m/s, mean within 2.8e-4, p = 0;
- rung 4, the frictionless a = 2 column to 0.3 s: u_F/√(2 g h0) = 0.934 at 2 cm, 1.027 at
  1 cm (physics.friction = false); with the tensor form's viscous step at φ = 0 (the
  grain-scale viscosity floor only) 0.903 at 2 cm, 1.035 at 1 cm;
- rung 3, a rigid block (bulk φ = 50°) 0.15 m × 5 cm on the sloped channel's reach: on 20°
  with a 10° bed 1.719 m/s² against g (sin θ − cos θ tan φ_w) = 1.730; with a 26° bed on 30°
  0.750 against 0.761, on 40° 2.636 against 2.640; on 20° it holds (body 8e-5 m/s);
- rung 5 in all of them: mass drift ≤ 2.3e-15, c − c* ≤ 1.3e-12, c ≥ 0;
- rung 9, 2 ranks: frictionless to ≤ 5e-15, tensor form's front within 3e-6 m.

Repeat: ``PYTHONPATH=$PWD python -m pytest -q -s tests/fem/test_fem_triangles.py``.
"""

import math
import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks
from _rungs import bounds_and_mass, min_c, track_min_c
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
    seen = track_min_c(sol)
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



def _block(slope: float, bed_deg: float, *extra):
    """Rung 3: a packed block 0.15 m long and 5 cm thick (vertically) on a reach of ``slope``.

    The 0.5 m reach joins a run-out (1 m channel); the block spans x = 0.15 .. 0.3 m and the
    mesh follows its outline. Its bulk friction is 50° (tan > 1, so that its vertical ends
    stand under the Drucker–Prager form: a cohesionless vertical face needs μ >= 1), the bed's
    ``bed_deg``: the rung is the bed's Coulomb law.
    """
    return FEMSolver(scene(
        *TENSOR, f"geometry.slope={slope}", "geometry.slope_length=0.5",
        "geometry.length=1.0", "geometry.height=0.15", "geometry.refine=2",
        "initial.x_start=0.15", "initial.x0=0.15", "initial.h0=0.05", "numerics.fem.h=0.02",
        "numerics.fem.dt=0.0025", "species[0].friction_angle=50",
        f"boundary.wall_friction_angle={bed_deg}", *extra))


def _body_velocity(sol, slope: float) -> float:
    """Mass-weighted velocity along the reach of the packed cells (c >= 0.9 c*) (m/s)."""
    t = np.array([math.cos(math.radians(slope)), -math.sin(math.radians(slope))])
    c = sol.c.x.array[: sol._nq]
    body = c >= 0.9 * sol.c_star
    m = c[body] * sol.vol.x.array[: sol._nq][body]
    num = sol.comm.allreduce(float((m * (cell_velocity(sol)[body] @ t)).sum()), op=MPI.SUM)
    return num / sol.comm.allreduce(float(m.sum()), op=MPI.SUM)


def _acceleration(slope: float, bed_deg: float, steps: int = 120) -> tuple[float, float]:
    """The block's fitted acceleration over 0.05 .. 0.3 s and g (sin θ − cos θ tan φ_w)."""
    sol = _block(slope, bed_deg)
    c_min, t, u = min_c(sol), [], []
    for _ in range(steps):
        sol.step()
        c_min = min(c_min, min_c(sol))
        t.append(sol.t)
        u.append(_body_velocity(sol, slope))
    t, u = np.array(t), np.array(u)
    keep = t > 0.05
    fitted = float(np.polyfit(t[keep], u[keep], 1)[0])
    th, phi = math.radians(slope), math.radians(bed_deg)
    expected = G * (math.sin(th) - math.cos(th) * math.tan(phi))
    print(f"\nblock on {slope:g}°, bed {bed_deg:g}°: {fitted:.4f} m/s² against {expected:.4f}")
    bounds_and_mass(sol, c_min)
    return fitted, expected


def test_rung3_block_on_a_20_degree_reach_slides_on_a_10_degree_bed():
    """θ = 20° > φ_w = 10°: g (sin θ − cos θ tan φ_w) = 1.730 m/s² within 5 % (measured
    1.719; 1.713–1.741 with the other bed loads tried)."""
    fitted, expected = _acceleration(20.0, 10.0)
    assert fitted == pytest.approx(expected, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("slope", [30.0, 40.0])
def test_rung3_block_on_a_steeper_reach_slides_at_the_coulomb_rate(slope):
    """θ > φ_w = 26°: measured 0.750 (30°, expected 0.761) and 2.636 m/s² (40°, 2.640).

    Loading the bed by max(p, weight above) without cos²θ gave 0.713 and 2.376 (the isotropic
    p exceeds the normal stress of the weight on a slope), by the weight above cos²θ alone
    0.772 and 2.655.
    """
    fitted, expected = _acceleration(slope, 26.0)
    assert fitted == pytest.approx(expected, rel=0.05)


@pytest.mark.slow
def test_rung3_block_on_a_20_degree_reach_holds_on_a_26_degree_bed():
    """θ = 20° < φ_w = 26°: the block stays put.

    Measured: the packed body's mean velocity 8e-5 m/s from 0.4 s on (its faces shed loose
    cells in the first 0.3 s: body up to 6e-3 m/s; 4 % of the mass ends loose, some of it
    running down the reach at up to 0.17 m/s, and the fastest packed facet, at the top of the
    downstream face, moves at 1.2e-3 m/s).
    """
    sol = _block(20.0, 26.0)
    late = []
    for n in range(200):  # 0.5 s
        sol.step()
        if n >= 160:
            late.append(_body_velocity(sol, 20.0))
    print(f"\nblock on 20°, bed 26°: body velocity over the last 0.1 s {np.abs(late).max():.2e}")
    assert np.abs(late).max() < 1e-3
    bounds_and_mass(sol)

MPI_SCRIPT = textwrap.dedent(
    """
    import json

    import femgran
    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    TRI = ["physics.fluid=none", "physics.collisions=false", "geometry.mesh=unstructured",
           "numerics.fem.h=0.02", "numerics.fem.dt=0.0025"]
    TENSOR = ["physics.coulomb=tensor", "numerics.fem.friction=regularised"]
    DAM = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8"]
    CASES = {
        "layer": (["initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                   "geometry.height=0.2", "boundary.solid_wall=free-slip",
                   "physics.friction=false"], 100, 50),
        "dam": (DAM + ["physics.friction=false"], 40, 10),
        "dam-tensor": (DAM + TENSOR, 40, 10),
        "sloped-tensor": (TENSOR + ["geometry.slope=20", "geometry.slope_length=0.6",
                                    "geometry.length=1.0", "geometry.height=0.15",
                                    "initial.x_start=0.0", "initial.x0=0.3",
                                    "initial.h0=0.05"], 20, 10),
    }


    def measure(name):
        extra, steps, every = CASES[name]
        s = scenes.get("set1", TRI + extra)
        sol = FEMSolver(s, MPI.COMM_WORLD)
        rows = []
        for n in range(1, steps + 1):
            sol.step()
            if n % every == 0:
                x, h = sol.deposit_profile()
                p_max = sol.comm.allreduce(float(sol.p.x.array[: sol._nq].max()), op=MPI.MAX)
                rows.append({"t": sol.t, "mass": sol.masses()[0],
                             "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                             "p_max": p_max, "kinetic": sol.kinetic_energy(),
                             "cells": sol.describe()["cells"]})
        return rows


    out = {name: measure(name) for name in CASES}
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(out))
    """
)


@pytest.mark.mpi
def test_rung9_two_ranks_give_the_serial_answer_on_triangles(tmp_path):
    """Serial and ``mpiexec -n 2`` on the unstructured flat and sloped channels.

    Frictionless (layer, dam break): every quantity to 1e-8 relative (measured ≤ 5e-15; the
    resting layer's kinetic energy is round-off, 1e-26 J/m, compared absolutely). Tensor form
    (dam break, block on the 20° reach): the mass to round-off and the front to the rung's
    1e-4 m (measured 3e-6 m after 40 steps); p_max and the kinetic energy part by ≈ 1e-2 and
    4e-3 after 40 steps, as on quadrilaterals (tests/fem/test_tensor_rheology.py: η ∝ p/|γ̇|
    feeds the direct solves' round-off back through p).
    """
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    serial = run_on_ranks(tmp_path, MPI_SCRIPT, "tri_on_ranks.py", 1, timeout=900.0)
    parallel = run_on_ranks(tmp_path, MPI_SCRIPT, "tri_on_ranks.py", 2, timeout=900.0)
    for case, rows in serial.items():
        assert len(parallel[case]) == len(rows)
        for a, b in zip(rows, parallel[case]):
            assert b["cells"] == a["cells"]
            assert b["mass"] == pytest.approx(a["mass"], rel=1e-12)
            assert b["front"] == pytest.approx(a["front"], abs=1e-4), (case, a["t"])
            if "tensor" not in case:
                for key in ("front", "p_max"):
                    assert b[key] == pytest.approx(a[key], rel=1e-8), (case, key, a["t"])
                assert b["kinetic"] == pytest.approx(a["kinetic"], rel=1e-8, abs=1e-20)
    assert serial["dam"][-1]["front"] > 0.15  # the column has spread


def test_sloped_set1_runs_in_the_fem_backend():
    """The packaged scene (tensor form, 20° reach, unstructured) builds and its column slides.

    The full run at h = 2 cm is in README.md (front stops at x = 0.560 m by 1 s).
    """
    s = scenes.get("sloped-set1", ["numerics.fem.h=0.04", "numerics.fem.dt=0.0025"])
    sol = FEMSolver(s)
    assert sol.simplex and sol.describe()["friction"] == "regularised"
    c_min = min_c(sol)
    for _ in range(40):  # 0.1 s
        sol.step()
        c_min = min(c_min, min_c(sol))
    speed = sol.max_speed()
    print(f"\nsloped-set1 at 4 cm: speed {speed:.3f} m/s at t = {sol.t:.2f} s")
    assert 0.1 < speed < math.sqrt(2 * G * s.h0)  # the column fails and slides, not freely
    bounds_and_mass(sol, c_min)
