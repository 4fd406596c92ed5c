"""The finite-volume reference tested as physics: statics, free fall, Coulomb sliding, heaps,
the frictionless front speed, conservation and bounds, and failure detection."""

import math

import numpy as np
import pytest

from femgran import scenes
from femgran.fv.solver import FVSolver, SolverDiverged
from femgran.scene import SceneError

G = 9.81
TAN26 = math.tan(math.radians(26.0))
DRY = ["physics.fluid=none", "physics.collisions=false"]


def scene(*extra):
    return scenes.get("set1", DRY + list(extra))


def layer(*extra):
    return scene("initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                 "geometry.height=0.2", "numerics.fv.dx=0.01", *extra)


def bounds_and_mass(sol):
    assert abs(sol.mass() / sol.mass0 - 1) < 1e-12
    assert sol.c.max() <= sol.c_star * (1 + 1e-9)
    assert sol.c.min() >= -1e-12


def test_resting_layer_is_hydrostatic():
    sol = FVSolver(layer("boundary.solid_wall=free-slip"))
    for _ in range(200):  # 0.5 s
        sol.step()
    assert sol.max_speed() < 1e-3
    y = sol.grid.yc
    exact = sol.c_star * sol.gamma * G * np.maximum(0.1 - y, 0.0)
    np.testing.assert_allclose(sol.p, np.broadcast_to(exact, sol.p.shape), rtol=1e-9, atol=1e-6)
    bounds_and_mass(sol)


def test_wall_friction_carries_part_of_the_weight_janssen():
    """With Coulomb side walls the layer still rests but the walls hold some weight."""
    sol = FVSolver(layer())
    for _ in range(200):
        sol.step()
    assert sol.max_speed() < 1e-3
    hydro = sol.c_star * sol.gamma * G * (0.1 - sol.grid.dy / 2)
    p_bottom = sol.p[:, 0]
    assert np.all(p_bottom <= hydro * (1 + 1e-9))
    assert p_bottom[0] < 0.95 * hydro  # next to a wall
    bounds_and_mass(sol)


def test_unpacked_cloud_falls_freely():
    s = scene("initial.x0=0.2", "initial.h0=0.1", "initial.x_start=0.1", "initial.y_start=0.3",
              "initial.concentration=0.5", "geometry.length=0.4", "geometry.height=0.6",
              "numerics.fv.dx=0.01")
    sol = FVSolver(s)
    for _ in range(40):  # 0.1 s: falls 4.9 cm, well above the bed
        sol.step()
    gr = sol.grid
    v = sol.v[:, 1:-1]
    # the core of the cloud; its donor-cell-diffused leading edge lags (numerical diffusion)
    core = gr.upwind_v(sol.c, v) > 0.9 * 0.5 * sol.c_star
    assert core.sum() > 50
    np.testing.assert_allclose(v[core], -G * sol.t, rtol=1e-2)
    _, vc = sol.cell_velocity()
    assert float((sol.c * vc).sum() / sol.c.sum()) == pytest.approx(-G * sol.t, rel=1e-2)
    assert np.all(sol.p == 0.0)
    bounds_and_mass(sol)


def _block(*extra):
    """A long thin packed block (0.4 m × 5 cm) at rest or launched, on a long channel."""
    return FVSolver(scene("initial.x0=0.4", "initial.h0=0.05", "initial.x_start=0.1",
                          "geometry.length=1.0", "geometry.height=0.2", *extra))


def _com_velocity(sol):
    uc, _ = sol.cell_velocity()
    return float((sol.c * uc).sum() / sol.c.sum())


@pytest.mark.parametrize("dx", [0.01, 0.005])
def test_launched_block_decelerates_at_g_tan_phi(dx):
    sol = _block(f"numerics.fv.dx={dx}")
    sol.u[1:-1, :][sol.grid.to_u(sol.c) > 0] = 1.0
    t, u = [], []
    for _ in range(70):
        sol.step()
        t.append(sol.t)
        u.append(_com_velocity(sol))
    t, u = np.array(t), np.array(u)
    keep = u > 0.2
    decel = -np.polyfit(t[keep], u[keep], 1)[0]
    assert decel == pytest.approx(G * TAN26, rel=0.05)
    bounds_and_mass(sol)


@pytest.mark.parametrize("tilt, rests", [(20.0, True), (24.0, True), (30.0, False)])
def test_layer_on_a_tilted_bed_rests_below_the_friction_angle(tilt, rests):
    """A layer from wall to wall under gravity tilted by θ is a heap of surface slope θ."""
    sol = FVSolver(layer(f"geometry.gravity_angle={tilt}"))
    peak = 0.0
    for _ in range(160):  # 0.4 s
        sol.step()
        peak = max(peak, sol.max_speed())
    if rests:
        assert peak < 1e-3
    else:
        assert sol.max_speed() > 0.05
    bounds_and_mass(sol)


def _core_velocity(sol):
    """Mean velocity of the packed cells within 10 cm of the block's centre of mass."""
    uc, _ = sol.cell_velocity()
    xc, _ = sol.grid.cell_centres()
    xm = (sol.c * xc).sum() / sol.c.sum()
    core = (sol.c >= 0.99 * sol.c_star) & (np.abs(xc - xm) < 0.1)
    return float(uc[core].mean())


@pytest.mark.parametrize("steep", [35.0, 45.0])
def test_block_slides_down_a_steep_tilt_at_the_coulomb_acceleration(steep):
    """Rotated gravity θ > φ: the block's core accelerates at g (sin θ − cos θ tan φ).

    Measured on the core because the block's free ends slump as it slides (the centre of mass
    then gains 8 % at 35°); at 30°, 4° above φ, the core itself deforms and gains 10 %.
    """
    sol = _block("numerics.fv.dx=0.01", f"geometry.gravity_angle={steep}",
                 "initial.x_start=0.05", "geometry.length=1.5")
    t, u = [], []
    for _ in range(60):
        sol.step()
        t.append(sol.t)
        u.append(_core_velocity(sol))
    th = math.radians(steep)
    expect = G * (math.sin(th) - math.cos(th) * TAN26)
    acc = np.polyfit(np.array(t[10:]), np.array(u[10:]), 1)[0]
    assert acc == pytest.approx(expect, rel=0.05)
    bounds_and_mass(sol)


def _heap(slope_deg):
    """A symmetric packed heap of surface slope θ in the middle of a wide box."""
    sol = FVSolver(scene("initial.x0=0.1", "initial.h0=0.05", "initial.concentration=0.01",
                         "geometry.length=0.6", "geometry.height=0.2", "numerics.fv.dx=0.005"))
    xc, yc = sol.grid.cell_centres()
    top = 0.06 - np.abs(xc - 0.3) * math.tan(math.radians(slope_deg))
    # cells fully under the surface are packed; the cut cell holds its filled fraction
    frac = np.clip((top - (yc - sol.grid.dy / 2)) / sol.grid.dy, 0.0, 1.0)
    sol.c = sol.c_star * frac
    sol.mass0 = sol.mass()
    return sol


def test_heap_below_friction_angle_stays_and_above_slumps():
    gentle = _heap(18.0)
    for _ in range(160):  # 0.4 s
        gentle.step()
    assert gentle.max_speed() < 1e-3
    bounds_and_mass(gentle)
    steep = _heap(40.0)
    moved = 0.0
    for _ in range(40):
        steep.step()
        moved = max(moved, steep.max_speed())
    assert moved > 0.05
    bounds_and_mass(steep)


def test_frictionless_front_speed_is_free_fall_speed():
    """Thesis §5.1.2: without friction u_F ≈ √(2 g h0)."""
    from femgran.run import run

    s = scene("physics.friction=false", "initial.aspect_ratio=2", "geometry.length=0.8",
              "numerics.fv.dx=0.01", "time.t_end=0.35")
    res = run(s, backend="fv")
    ratio = res.summary["front_speed_max"] / math.sqrt(2 * G * s.h0)
    assert ratio == pytest.approx(1.0, abs=0.10)
    assert res.summary["mass_drift_rel"] < 1e-12
    assert res.summary["c_overshoot_max"] < 1e-3 * 0.6


def test_unsupported_physics_is_refused_before_solving():
    with pytest.raises(SceneError, match="physics.rheology: the fv backend has constant"):
        FVSolver(scenes.get("set1", ["physics.rheology=mu_i"]))
    with pytest.raises(SceneError, match="geometry.slope: the fv backend"):
        FVSolver(scenes.get("sloped-set1", ["physics.coulomb=thesis"]))


HUGE_DT = ["physics.friction=false", "initial.aspect_ratio=2", "geometry.length=0.8",
           "numerics.fv.dx=0.02", "numerics.fv.dt=0.04", "time.output_interval=0.04"]


def test_time_step_far_beyond_the_transport_limit_is_caught():
    """Δt = 40 ms on 2 cm cells (Courant ≈ 2–4) without step halving: stopped within a few
    steps, naming time, step, field and place."""
    sol = FVSolver(scene(*HUGE_DT, "numerics.fv.max_halvings=0"))
    with pytest.raises(SolverDiverged) as exc:
        for _ in range(20):
            sol.step()
    assert exc.value.step <= 10 and exc.value.field == "c"
    msg = str(exc.value)
    assert "outflow Courant number" in msg and "t = " in msg and "cell (" in msg


def test_step_halving_rescues_a_too_large_time_step():
    sol = FVSolver(scene(*HUGE_DT))
    infos = []
    for _ in range(8):
        ahead = sol.start_courant(sol.dt) > 1.0 + 1e-9  # split without being tried
        infos.append((ahead, sol.step()))
    assert max(i.substeps for _, i in infos) > 1
    # an attempt redone as two halves is charged to the step as "rejected" time
    assert all((i.substeps > 1) == (i.timings.get("rejected", 0.0) > 0)
               for ahead, i in infos if not ahead)
    assert all(i.substeps > 1 for ahead, i in infos if ahead)
    assert sol.t == pytest.approx(8 * 0.04)
    bounds_and_mass(sol)


@pytest.mark.parametrize("halvings", [0, 6])
def test_a_friction_projection_that_does_not_converge_halves_the_step(monkeypatch, halvings):
    """A step whose friction projection fails is redone as two half steps, as the FEM's is;
    without halvings the run stops naming the sub-step and Δt. (The first friction solve of
    the run is made to fail. Measured case, the dry a = 2 column at 0.25 cm cells, Δt = 1 ms,
    donor rule: stopped at t = 0.065 s on KKT error 2e-6 before; with the halvings at 0.081 s,
    failing even at Δt/64 on KKT error 2.7e-7: not rescued there.)"""
    from femgran.fv import solver as fv_solver

    real, calls = fv_solver.solve_box_qp, []

    def failing_once(A, b, lower, upper, **kw):
        res = real(A, b, lower, upper, **kw)
        calls.append(kw.get("tridiagonal", False))
        if kw.get("tridiagonal") and calls.count(True) == 1:  # the friction chains' solve
            res.converged = False
        return res

    monkeypatch.setattr(fv_solver, "solve_box_qp", failing_once)
    sol = FVSolver(scene("initial.aspect_ratio=2", "geometry.length=0.8", "numerics.fv.dx=0.02",
                         "numerics.fv.dt=0.0025", f"numerics.fv.max_halvings={halvings}"))
    if halvings == 0:
        with pytest.raises(SolverDiverged, match=r"friction: friction projection did not"
                           r" converge \(KKT error .*\), even at Δt/1"):
            sol.step()
        return
    info = sol.step()
    assert info.substeps == 2 and info.timings["rejected"] > 0.0
    assert sol.t == pytest.approx(0.0025)
    bounds_and_mass(sol)


def test_stable_configuration_is_not_flagged():
    s = scene("physics.friction=false", "initial.aspect_ratio=2", "geometry.length=0.8",
              "numerics.fv.dx=0.02", "numerics.fv.dt=0.0025")
    sol = FVSolver(s)
    for _ in range(120):
        sol.step()
    bounds_and_mass(sol)


def test_collisional_viscosity_of_a_sheared_packed_layer():
    """Thesis 2.21–2.24: in simple shear u = γ̇ y, μ_c = γ d² f_b(c) γ̇ (T = (d γ̇)²)."""
    from femgran.closures.kinetic import collisional_viscosity_factor

    sol = FVSolver(layer("physics.collisions=true"))
    rate = 5.0
    sol.u[1:-1, :] = rate * sol.grid.yc[None, :]
    coll = sol._collisional(sol.c)
    sp_ = sol.scene.species[0]
    inside = (slice(3, 27), slice(2, 8))  # away from walls and the free surface
    expect = sp_.density * sp_.diameter**2 * rate * collisional_viscosity_factor(
        sol.c_star, sp_.restitution)
    np.testing.assert_allclose(coll["mu"][inside], expect, rtol=1e-10)
    assert np.all(coll["mu"][sol.c == 0] == 0)


def test_collapse_with_collisional_stress_conserves_and_comes_to_rest():
    from femgran.run import run

    s = scene("physics.collisions=true", "initial.aspect_ratio=2", "geometry.length=0.8",
              "numerics.fv.dx=0.02", "time.t_end=2.0")
    res = run(s, backend="fv")
    assert res.status == "completed"
    assert res.summary["time_to_rest"] is not None
    assert res.summary["mass_drift_rel"] < 1e-12 and res.summary["c_overshoot_max"] < 1e-3 * 0.6


def test_buoyancy_only_gives_the_reduced_weight():
    """In water with buoyancy alone a resting layer's pressure is c (γ − γ0) g (h0 − y) and a
    cloud falls at g′ = (γ − γ0)/γ g (thesis §4.1)."""
    water = ["physics.fluid=buoyancy", "physics.collisions=false"]
    s = scenes.get("set4", water + ["initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                                    "geometry.height=0.2", "numerics.fv.dx=0.01",
                                    "boundary.solid_wall=free-slip"])
    sol = FVSolver(s)
    for _ in range(100):
        sol.step()
    exact = sol.c_star * (2500.0 - 1000.0) * G * np.maximum(0.1 - sol.grid.yc, 0.0)
    np.testing.assert_allclose(sol.p, np.broadcast_to(exact, sol.p.shape), rtol=1e-9, atol=1e-6)
    cloud = FVSolver(scenes.get("set4", water + [
        "initial.x0=0.2", "initial.h0=0.1", "initial.x_start=0.1", "initial.y_start=0.3",
        "initial.concentration=0.5", "geometry.length=0.4", "geometry.height=0.6",
        "numerics.fv.dx=0.01"]))
    for _ in range(40):
        cloud.step()
    _, vc = cloud.cell_velocity()
    g_reduced = G * (2500.0 - 1000.0) / 2500.0
    assert float((cloud.c * vc).sum() / cloud.c.sum()) == pytest.approx(-g_reduced * cloud.t,
                                                                       rel=1e-2)


def test_energy_growth_is_caught():
    """A state with more kinetic energy than gravity released stops with a clear message."""
    sol = FVSolver(layer("boundary.solid_wall=free-slip"))
    sol.step()
    sol.u[1:-1, :][sol.grid.to_u(sol.c) > 0] = 5.0  # 5 m/s from nowhere
    with pytest.raises(SolverDiverged, match="energy growth: kinetic . potential energy"):
        sol._check_energy()


def test_energy_regained_after_dissipation_is_caught():
    """Energy that friction has dissipated may not come back.

    The launched block (1 m/s) loses most of its kinetic energy to friction in 0.125 s; given
    its speed back, it holds no more energy than the run started with (the bound the check
    used before), but far more than the lowest the run has had: energy growth.
    """
    sol = _block("numerics.fv.dx=0.02")
    sol.u[1:-1, :][sol.grid.to_u(sol.c) > 0] = 1.0
    ke0 = sol.kinetic_energy()
    for _ in range(50):
        sol.step()  # each step passes the check
    assert sol.kinetic_energy() < 0.25 * ke0
    sol.u[1:-1, :][sol.grid.to_u(sol.c) > 0] = 1.0
    assert sol.kinetic_energy() < sol._pe0 - sol.potential_energy()  # the old bound holds
    with pytest.raises(SolverDiverged, match="energy growth") as err:
        sol._check_energy()
    assert "t = 0.125 s, step 50" in str(err.value)
