"""The frame-indifferent rheology on the FEM backend (DESIGN.md §2, §3.1 item 3): the tensor form
as an implicit viscous step, η = (c/c*) clip(μ p/|γ̇|_reg, η_min, η_max), with Coulomb walls as
a boundary term of the same law (femgran.fem.viscous).

Measured when these tests were written (1 cm cells, Δt = 2.5 ms unless stated):

- launched block on a flat bed (Coulomb bed): deceleration 4.770 m/s² against g tan φ = 4.785;
- a wall-to-wall layer under gravity tilted 20° (φ = 26°): peak speed 1.0e-3 m/s in the loading
  transient (t ≈ 0.05 s), creep 1.3e-4 m/s at 0.4 s and decaying, against the bound 5.0e-4 m/s
  derived in :func:`creep_bound`; with η_max = 1e6 Pa s: 9.6e-5 (bound 1.1e-4); with δ = 1e-2
  1/s and η_max = 1e6: a steady 4.9e-4 (bound 1.1e-3) — the creep scales with δ;
- strain of a rigid rotation 4e-12 1/s (round-off), of a simple shear γ̇: exactly γ̇/2;
- μ(I) in the creeping 20° layer: I ≪ I0 (printed), μ within 0.1 % of tan φ;
- frictionless dam break with the floor η_min = 0.77 Pa s: u_F within 10 % of √(2 g h0) and
  within 2 % of the projection scheme's.

Found, not asserted: the same wall-to-wall layer tilted 30° (above φ) reaches only 1.5e-2 m/s
and slows to 1e-3 m/s by 0.4 s with the tensor form (the thesis form slides, > 0.05 m/s).
"""

import math
import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks
from test_friction import _block, _mean_velocity, _unit_x, friction_layer
from test_ladder import bounds_and_mass, dam_break, min_c

from femgran import scenes
from femgran.closures import kinetic
from femgran.fem.solver import FEMSolver
from femgran.run import run

G = 9.81
TAN26 = math.tan(math.radians(26.0))
TENSOR = ["physics.coulomb=tensor", "numerics.fem.friction=regularised"]


def test_tensor_scenes_build_the_viscous_step_and_the_default_is_unchanged():
    base = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=1",
            "geometry.length=0.4", "numerics.fem.h=0.02"]
    default = FEMSolver(scenes.get("set1", base))
    assert default.viscous is None and default.describe()["friction"] == "projection"
    tensor = FEMSolver(scenes.get("set1", base + TENSOR))
    assert tensor.friction is None and tensor.describe()["friction"] == "regularised"
    assert tensor.viscous.ksp.getOptionsPrefix() == "femgran_rheology_"
    # the grain-scale floor ρ √g d^1.5 for 3 mm beads at c* = 0.6: ≈ 0.77 Pa s
    assert tensor.viscous.prm["eta_min"] == pytest.approx(0.772, rel=1e-3)
    given = FEMSolver(scenes.get("set1", base + TENSOR + ["numerics.fem.viscosity_floor=0.1"]))
    assert given.viscous.prm["eta_min"] == 0.1


def test_launched_block_decelerates_at_g_tan_phi_with_coulomb_bed():
    """(1) Rigid sliding: no internal strain; the bed's regularised Coulomb term brakes."""
    sol = _block(*TENSOR)
    both = 0.5 * (sol._c_sides[0] + sol._c_sides[1]) > 0
    ex = _unit_x(sol)
    sol.u.x.array[:] = np.where(both & (ex != 0), ex, 0.0) * sol.inner  # u = 1 m/s
    sol._reference_state()
    t, u = [], []
    for _ in range(70):
        sol.step()
        t.append(sol.t)
        u.append(_mean_velocity(sol))
    t, u = np.array(t), np.array(u)
    keep = u > 0.2
    decel = -np.polyfit(t[keep], u[keep], 1)[0]
    print(f"\nblock deceleration {decel:.4f} m/s² (g tan φ = {G * TAN26:.4f})")
    assert decel == pytest.approx(G * TAN26, rel=0.05)
    bounds_and_mass(sol)


def creep_bound(sol, tilt_deg: float, depth: float) -> float:
    """Largest creep speed (m/s) of a layer of ``depth`` (m) tilted below φ.

    In a creeping state the stress holds the layer's weight, |τ| <= τ_d = ρ g sin θ H at the
    bed, and the material is below yield, r = |τ|/(μ p) <= tan θ/tan φ < 1 (infinite-slope
    stress ratio). Where η = μ p/|γ̇|_reg is below the cap, |τ| = μ p γ̇/√(γ̇² + δ²) gives
    γ̇ = δ r/√(1 − r²); where η = η_max, γ̇ = |τ|/η_max <= τ_d/η_max. So
    γ̇ <= max(δ r/√(1 − r²), τ_d/η_max) and the surface creeps at most γ̇ H, plus the bed's
    slip, δ_w r/√(1 − r²) with δ_w = δ h (the wall term's regularisation).
    """
    prm = sol.viscous.prm
    theta = math.radians(tilt_deg)
    r = math.tan(theta) / prm["mu_s"]
    rho = sol.gamma * sol.c_star
    tau_d = rho * G * math.sin(theta) * depth
    rate = max(prm["delta"] * r / math.sqrt(1 - r**2), tau_d / prm["eta_max"])
    slip = prm["delta"] * prm["h"] * r / math.sqrt(1 - r**2)
    return rate * depth + slip


@pytest.mark.parametrize("extra", [
    [],
    ["numerics.fem.viscosity_cap=1e6"],
    ["numerics.fem.sign_width=1e-2", "numerics.fem.viscosity_cap=1e6"],
])
def test_layer_tilted_20_degrees_creeps_below_the_regularisation_bound(extra):
    """(2) Below φ the regularised law cannot hold exactly: it creeps, below the δ bound."""
    sol = FEMSolver(friction_layer("geometry.gravity_angle=20", *TENSOR, *extra))
    c_min, speeds = min_c(sol), []
    for _ in range(160):  # 0.4 s
        sol.step()
        speeds.append(sol.max_speed())
        c_min = min(c_min, min_c(sol))
    creep = float(np.mean(speeds[-40:]))  # the last 0.1 s
    bound = creep_bound(sol, 20.0, 0.1)
    print(f"\n20° layer {extra}: peak {max(speeds):.2e} m/s, creep (last 0.1 s) {creep:.2e}"
          f" m/s, bound {bound:.2e} m/s")
    assert creep < bound
    assert max(speeds) < 1e-2  # no slide: the transient stays an order below a slide
    bounds_and_mass(sol, c_min)


def test_strain_of_rigid_rotation_is_zero_and_of_simple_shear_is_the_rate():
    """(3) Frame indifference of the discrete strain, and τ = η γ̇ in simple shear."""
    from dolfinx import fem

    sol = FEMSolver(scenes.get("set1", [
        "physics.fluid=none", "physics.collisions=false", *TENSOR, "initial.x0=0.05",
        "initial.h0=0.03", "geometry.length=0.1", "geometry.height=0.06",
        "numerics.fem.h=0.01"]))
    vs = sol.viscous
    xv = vs.T1.tabulate_dof_coordinates()[: vs._nt // 4]
    # vertices two cells from the walls: the wall dofs are dropped from the lifting
    far = (xv[:, 0] > 0.015) & (xv[:, 0] < 0.085) & (xv[:, 1] > 0.015) & (xv[:, 1] < 0.045)
    assert far.sum() == 21
    omega, rate = 3.0, 2.0

    def strains(field):
        u = fem.Function(sol.V)
        u.interpolate(field)
        return vs.strains(u)

    d_cell, d_vert = strains(lambda x: np.vstack([-omega * (x[1] - 0.03), omega * (x[0] - 0.05)]))
    assert np.abs(d_cell).max() < 1e-10 * omega
    assert np.abs(d_vert[far]).max() < 1e-10 * omega
    assert np.abs(kinetic.shear_rate(d_vert[far])).max() < 1e-9 * omega
    d_cell, d_vert = strains(lambda x: np.vstack([rate * x[1], np.zeros_like(x[0])]))
    np.testing.assert_allclose(d_vert[far][:, 0, 1], rate / 2, rtol=1e-10)
    np.testing.assert_allclose(kinetic.shear_rate(d_vert[far]), rate, rtol=1e-10)
    eta = 5.0
    np.testing.assert_allclose(2 * eta * d_vert[far][:, 0, 1], eta * rate, rtol=1e-10)  # τ = ηγ̇
    xc = sol._xc
    inner_cells = (xc[:, 1] > 0.01) & (xc[:, 1] < 0.05) & (xc[:, 0] > 0.01) & (xc[:, 0] < 0.09)
    np.testing.assert_allclose(d_cell[inner_cells][:, 0, 1], rate / 2, rtol=1e-10)
    # a pure extension has no shear, and its normal strains are the cells' own
    d_cell, d_vert = strains(lambda x: np.vstack([rate * x[0], -rate * x[1]]))
    np.testing.assert_allclose(d_cell[:, 0, 0], rate, rtol=1e-10)
    np.testing.assert_allclose(d_vert[far][:, 0, 0], rate, rtol=1e-10)
    assert np.abs(d_vert[far][:, 0, 1]).max() < 1e-9 * rate


def test_mu_of_i_tends_to_tan_phi_in_slow_creep():
    """(4) μ(I) → μs = tan φ as I → 0: the creeping 20° layer runs at I ≪ I0."""
    sol = FEMSolver(friction_layer("geometry.gravity_angle=20", *TENSOR,
                                   "physics.rheology=mu_i"))
    for _ in range(120):
        sol.step()
    vs = sol.viscous
    d_cell, _ = vs.strains(sol.u)
    p = sol._friction_pressure(sol.p.x.array[: sol._nq])
    packed = sol.c.x.array[: sol._nq] > 0.99 * sol.c_star
    rate = kinetic.shear_rate(d_cell[packed])
    i_num = kinetic.inertial_number(rate, p[packed], vs.prm["diameter"], sol.gamma)
    mu = kinetic.mu_of_i(i_num, vs.prm["mu_s"], vs.prm["dmu"], vs.prm["i0"])
    print(f"\nμ(I) creep: speed {sol.max_speed():.2e} m/s, I max {i_num.max():.2e},"
          f" μ max {mu.max():.5f} (tan φ = {TAN26:.5f})")
    assert vs.prm["rheology"] == "mu_i"
    assert i_num.max() < 1e-3 * vs.prm["i0"]
    np.testing.assert_allclose(mu, TAN26, rtol=1e-3)
    assert sol.max_speed() < 1e-3


def test_frictionless_front_speed_is_unchanged_by_the_viscosity_floor():
    """(5) Without friction the viscous step has η = η_min only: u_F ≈ √(2 g h0)."""
    out = {}
    for name, extra in (("projection", []), ("tensor", TENSOR)):
        s = dam_break(*extra)
        res = run(s, backend="fem")
        assert res.status == "completed"
        out[name] = res.summary["front_speed_max"]
    free = math.sqrt(2 * G * s.h0)
    print(f"\nfrictionless u_F: projection {out['projection']:.3f}, tensor + η_min"
          f" {out['tensor']:.3f}, √(2gh0) = {free:.3f} m/s")
    assert out["tensor"] / free == pytest.approx(1.0, abs=0.10)
    assert out["tensor"] == pytest.approx(out["projection"], rel=0.05)


SCRIPT = textwrap.dedent(
    """
    import json

    import femgran
    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=false",
                            "physics.coulomb=tensor", "numerics.fem.friction=regularised",
                            "physics.rheology=mu_i", "numerics.fem.h=0.01",
                            "numerics.fem.dt=0.0025", "initial.aspect_ratio=2",
                            "initial.x0=0.1", "geometry.length=0.8"])
    sol = FEMSolver(s, MPI.COMM_WORLD)
    rows = []
    for n in range(1, 21):
        sol.step()
        if n % 5 == 0:
            x, h = sol.deposit_profile()
            p_max = sol.comm.allreduce(float(sol.p.x.array[: sol._nq].max()), op=MPI.MAX)
            rows.append({"mass": sol.masses()[0], "p_max": p_max,
                         "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                         "kinetic": sol.kinetic_energy(), "p_corner": sol.corner_pressure()})
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(rows))
    """
)


def _run_script(tmp_path, ranks):
    return run_on_ranks(tmp_path, SCRIPT, "tensor_on_ranks.py", ranks)


@pytest.mark.mpi
def test_tensor_form_on_two_ranks_gives_the_serial_answer(tmp_path):
    """(6) Serial and mpiexec -n 2 agree to 1e-8 on a short μ(I) collapse (20 steps).

    Measured: to 1e-14 over the first 20 steps; from there (t ≈ 0.05 s, as the column starts
    to fail) a round-off difference grows about 8× per step — serial PETSc LU against serial
    MUMPS differ by 4e-9 in p_max at step 27 and 5e-6 at step 30 — in the near-static zones
    where η = μ p/|γ̇|_reg responds to velocities of the size of the regularisation.
    """
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    serial = _run_script(tmp_path, 1)
    parallel = _run_script(tmp_path, 2)
    assert len(parallel) == len(serial) == 4
    for a, b in zip(serial, parallel):
        for key, value in a.items():
            assert b[key] == pytest.approx(value, rel=1e-8, abs=1e-12), key


@pytest.mark.slow
def test_mu_of_i_runout_approaches_the_peer_solver_under_refinement():
    """(7) The a = 2 dry column with μ(I) and the grain-scale floor at h = 2, 1, 0.5 cm.

    The rung (DESIGN.md §3.1): the runout converges toward the established incompressible
    solver's 3.89 x0 on identical physics (a prototype of this scheme reached 3.64 / 3.76 /
    3.80 x0 at 1 / 0.5 / 0.25 cm). FAILS at present: measured (Δt = 1 ms, t_end = 1.5 s, none
    at rest by then) runout 2.06 / 1.89 / 1.96 x0, u_F 0.316 / 0.308 / 0.371 m/s — the front
    is about 5× too slow; 38 / 124 / 303 ms per step on 800 / 3200 / 12800 cells.
    """
    out = []
    for h in (0.02, 0.01, 0.005):
        s = scenes.get("set1", [
            "physics.fluid=none", "physics.collisions=false", *TENSOR, "physics.rheology=mu_i",
            "initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
            f"numerics.fem.h={h}", "numerics.fem.dt=0.001", "time.t_end=1.5",
            "output.paraview=false", "output.png=false"])
        res = run(s, backend="fem")
        assert res.status == "completed"
        sm = res.summary
        out.append((h, sm["runout"], sm["front_speed_max"], sm["time_to_rest"]))
        print(f"\nh = {h} m: runout {sm['runout']:.3f} x0, u_F {sm['front_speed_max']:.3f} m/s,"
              f" rest at {sm['time_to_rest']} s, wall {sm['wall_time_s']:.0f} s")
    runouts = [r for _, r, _, _ in out]
    assert abs(runouts[2] - runouts[1]) < abs(runouts[1] - runouts[0])
    assert runouts[2] == pytest.approx(3.89, rel=0.10)
