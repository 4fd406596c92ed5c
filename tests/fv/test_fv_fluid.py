"""The laminar two-phase model of the FV reference (thesis 2.25–2.27) tested as physics: a fluid
at rest over a resting packed layer, hindered settling at the terminal slip of the thesis's drag
law, conservation of the solid and of the mixture volume, the dam break slowed by water, and the
backend interface with a fluid."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from femgran import scenes
from femgran.closures.drag import drag_function
from femgran.fv.solver import PACKING_TOL, FVSolver
from femgran.fv.turbulence import K_SEED
from femgran.run import run

G = 9.81
LAMINAR = ["physics.fluid=laminar", "physics.collisions=false"]
LAYER = ["initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3", "geometry.height=0.2",
         "numerics.fv.dx=0.01", "boundary.solid_wall=free-slip"]
DAM = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8", "numerics.fv.dx=0.02"]


def _speeds(sol):
    fl = sol.fluid
    return max(np.abs(a).max() for a in (sol.u, sol.v, fl.u0, fl.v0))


def test_fluid_at_rest_over_a_resting_packed_layer():
    """Water over a packed layer (no-slip fluid walls): nothing moves, the fluid pressure is
    hydrostatic γ0 g (H − y) + const and the grains carry only their reduced weight,
    p = c (γ − γ0) g (h0 − y), as the buoyancy-only mode gives (thesis §2.2.1)."""
    sol = FVSolver(scenes.get("set4", LAMINAR + LAYER))
    assert sol.fluid.no_slip
    peak = 0.0
    for _ in range(200):  # 0.5 s
        sol.step()
        peak = max(peak, _speeds(sol))
    assert peak < 1e-6
    _, yc = sol.grid.cell_centres()
    head = sol.fluid.p0 + 1000.0 * G * yc  # constant if hydrostatic
    assert np.ptp(head) <= 1e-6 * 1000.0 * G * 0.2
    reduced = sol.c_star * (2500.0 - 1000.0) * G * np.maximum(0.1 - sol.grid.yc, 0.0)
    assert np.abs(sol.p - reduced[None, :]).max() <= 1e-6 * reduced.max()
    assert abs(sol.mass() / sol.mass0 - 1) < 1e-12


def test_dilute_suspension_settles_at_the_hindered_terminal_slip():
    """A uniform suspension (c = 0.05 of 0.2 mm grains in water, thesis set 6) settles at the
    slip speed where drag balances the reduced weight in the closed box.

    Far from the bed and the top of the suspension the fields are uniform, so the steady
    equations (2.26)–(2.27) with p = 0 (unpacked), no acceleration and no stress gradients are,
    vertically, with w = v0 − v the slip:
        fluid:  0 = −c0 γ0 g − c0 ∂p0/∂y − K w,
        solid:  0 = −c γ g − c ∂p0/∂y + K w.
    Their sum gives ∂p0/∂y = −(c0 γ0 + c γ) g: the fluid pressure carries the weight of the
    suspended grains. Put back into the fluid's equation,
        K(c, c0, |w|) w = c0 (c0 γ0 + c γ) g − c0 γ0 g = c c0 (γ − γ0) g,
    solved for w with the thesis's drag function (2.41–2.43). The closed box imposes zero net
    volume flux through every horizontal line, the mixture constraint c0 v0 + c v = 0, so the
    grains settle at v = −c0 w while the displaced fluid rises at v0 = c w.
    """
    c = 0.05
    s = _suspension("set6", c)
    sp_, fl = s.species[0], s.fluid
    assert sp_.diameter == 0.0002 and s.boundary.fluid_wall == "no-slip"
    reduced = c * (1 - c) * (sp_.density - fl.density) * G
    w = brentq(lambda x: drag_function(c, 1 - c, x, sp_.diameter, fl.density, fl.viscosity) * x
               - reduced, 1e-8, 1.0)
    sol = FVSolver(s)
    for _ in range(80):  # 0.2 s: the grains settle 3.5 mm, the bed grows by less than 1 mm
        sol.step()
    _, vc = sol.cell_velocity()
    _, zc = sol.fluid.cell_velocity()
    core = (slice(2, 8), slice(12, 22))  # 12–22 cm above the bed, away from the side walls
    assert np.allclose(sol.c[core], c)  # still the uniform suspension
    # the front (top of the suspension) is far above the bed
    rows = np.nonzero((sol.c > 0.5 * c).any(axis=0))[0]
    assert sol.grid.yc[rows.max()] > 0.25 and (sol.c[:, 5] < 1.01 * c).all()
    slip = zc[core] - vc[core]
    assert slip.mean() == pytest.approx(w, rel=1e-2)
    assert np.ptp(slip) < 1e-3 * w
    assert vc[core].mean() == pytest.approx(-(1 - c) * w, rel=1e-2)
    assert zc[core].mean() == pytest.approx(c * w, rel=1e-2)


def _suspension(scene_name, c, *extra):
    return scenes.get(scene_name, LAMINAR + [
        "initial.x0=0.1", "initial.h0=0.3", f"initial.concentration={c / 0.6}",
        "geometry.length=0.1", "geometry.height=0.4", "numerics.fv.dx=0.01",
        "boundary.solid_wall=free-slip", "numerics.fv.friction_pressure=packing", *extra])


def test_suspension_starts_to_fall_with_the_two_phase_inertia():
    """A uniform suspension of 3 mm grains (c = 0.05, drag time ≈ 1 s) released at rest.

    Before drag matters, (2.26)–(2.27) with the counterflow c v + c0 v0 = 0 give
        c γ a = −c γ g − c ∂p0/∂y,   c0 γ0 a0 = −c0 γ0 g − c0 ∂p0/∂y,   c a + c0 a0 = 0,
    so a = −g c0 (γ − γ0)/(c γ0 + c0 γ) = −0.588 g: 2 % less than g′ = (γ − γ0)/γ g, the
    displaced fluid having to be accelerated upward (a0 = −c a/c0).
    """
    c = 0.05
    sol = FVSolver(_suspension("set4", c))
    sol.step()
    a = -G * (1 - c) * (2500.0 - 1000.0) / (c * 1000.0 + (1 - c) * 2500.0)
    _, vc = sol.cell_velocity()
    _, zc = sol.fluid.cell_velocity()
    core = (slice(2, 8), slice(12, 22))
    assert vc[core].mean() == pytest.approx(a * sol.t, rel=5e-3)
    assert zc[core].mean() == pytest.approx(-c / (1 - c) * a * sol.t, rel=5e-3)


@pytest.mark.parametrize("wall, factor", [("no-slip", 2.0), ("free-slip", 0.0)])
def test_fluid_walls_are_half_cell_conductances(wall, factor):
    """§3.2: the fluid's tangential wall condition. On a uniform velocity the fluid's momentum
    operator gives ρ0ΔV/Δt plus, at the faces next to a wall, the conductance to the wall's
    zero velocity: 2 μ0 A/Δ for a no-slip wall (half a cell away), none for free slip, and
    μ0 A/Δ across the walls normal to the component (its zero normal velocity)."""
    sol = FVSolver(scenes.get("set4", LAMINAR + LAYER + [f"boundary.fluid_wall={wall}"]))
    gr, fl = sol.grid, sol.fluid
    sol._h = sol.dt
    mu, dx, dy = fl.mu0, gr.dx, gr.dy
    still = (np.zeros((gr.nx + 1, gr.ny)), np.zeros((gr.nx, gr.ny + 1)))
    for comp, shape, tangential, normal in (("u", (gr.nx - 1, gr.ny), mu * dx / dy, mu * dy / dx),
                                            ("v", (gr.nx, gr.ny - 1), mu * dy / dx, mu * dx / dy)):
        m0 = np.full(shape, 1000.0 * gr.cell_volume)
        A, _, _ = fl._fluid_matrix(sol, m0, np.zeros(shape), still, np.zeros(shape), comp)
        extra = (A @ np.ones(A.shape[0])).reshape(shape) - m0 / sol.dt
        expect = np.zeros(shape)
        walls_t = (slice(None), [0, -1]) if comp == "u" else ([0, -1], slice(None))
        walls_n = ([0, -1], slice(None)) if comp == "u" else (slice(None), [0, -1])
        expect[walls_t] += factor * tangential
        expect[walls_n] += normal
        np.testing.assert_allclose(extra, expect, rtol=1e-9, atol=1e-12 * m0.max() / sol.dt)


def test_dam_break_in_water_conserves_solid_and_mixture_volume():
    """Every step: solid mass to round-off, c <= c*, and the fluid's own continuity
    c0' − c0 = −Δt/ΔV Σ_f A [(1 − c̄) u0]_f with c0 := 1 − c (c̄ the mean of a face's two
    cells, the fluid's face fraction) to the pressure solver's tolerance in every cell: the
    mixture constraint Σ_f A [(1 − c̄) u0 + ĉ u]_f = 0 with the transport's donor flux ĉ u."""
    sol = FVSolver(scenes.get("set4", LAMINAR + DAM))
    gr = sol.grid
    worst = 0.0
    moved = 0.0
    for _ in range(100):  # 0.25 s, through the collapse
        c_old = sol.c.copy()
        sol.step()
        assert abs(sol.mass() / sol.mass0 - 1) < 1e-12
        assert sol.c.max() <= sol.c_star * (1 + 1e-9) and sol.c.min() >= -1e-12
        fl = sol.fluid
        outflow = gr.divergence((1 - gr.to_u(c_old)) * fl.u0[1:-1, :],
                                (1 - gr.to_v(c_old)) * fl.v0[:, 1:-1])
        gain = (1 - sol.c) - (1 - c_old)
        worst = max(worst, np.abs(gain + sol.dt / gr.cell_volume * outflow).max())
        assert sol.fluid.mixture_residual <= PACKING_TOL
        moved = max(moved, sol.max_speed())
    assert worst <= PACKING_TOL
    assert moved > 0.2  # it did collapse


def test_front_in_water_is_slower_than_in_no_fluid():
    """Thesis §5.1: in water the front speed drops (set 4, a = 2, 0.5 s)."""
    out = {}
    for fluid in ("none", "laminar"):
        s = scenes.get("set4", [f"physics.fluid={fluid}", "physics.collisions=false", *DAM,
                                "time.t_end=0.5"])
        res = run(s, backend="fv")
        assert res.status == "completed" and res.summary["steps_not_converged"] == 0
        assert res.summary["mass_drift_rel"] < 1e-12
        out[fluid] = res.summary
    dry, water = out["none"], out["laminar"]
    assert water["front_speed_max"] < 0.8 * dry["front_speed_max"]
    assert water["x_front_final"] < dry["x_front_final"]
    assert water["froude"] is not None and dry["froude"] is None


def test_backend_interface_with_a_fluid(tmp_path):
    import pyvista

    dry = FVSolver(scenes.get("set4", ["physics.fluid=none", "physics.collisions=false", *DAM]))
    assert dry.fluid is None  # a dry scene builds no fluid unknowns
    s = scenes.get("set4", LAMINAR + DAM + ["time.t_end=0.05", "time.output_interval=0.025"])
    res = run(s, backend="fv", out=tmp_path)
    gr = dry.grid
    assert res.summary["dofs"] == dry.describe()["dofs"] + gr.n_u + gr.n_v + gr.n_cells
    assert res.summary["fluid"] == "laminar"
    img = pyvista.read(str(tmp_path / "fields" / "fields_00002.vti"))
    for name in ("c", "p_solid", "u_solid", "u_fluid", "p_fluid"):
        assert name in img.cell_data
    # the collapse has started: the fluid moves and its kinetic energy is counted
    sol = FVSolver(s)
    for _ in range(10):
        sol.step()
    fluid_ke = sol.fluid.kinetic_energy(sol.grid, sol.c)
    assert fluid_ke > 0 and sol.kinetic_energy() > fluid_ke
    assert math.isfinite(sol.potential_energy())


# -- k–ε (thesis 2.14–2.16) ------------------------------------------------------------------

KEPS = ["physics.fluid=k-epsilon", "physics.collisions=false"]


def test_homogeneous_turbulence_decays_as_the_k_epsilon_ode():
    """Uniform k, ε in a fluid at rest (over a resting layer): no production, so
    dk/dt = −ε, dε/dt = −c2ε ε²/k, whose solution is k = k0 (1 + (c2ε − 1) ε0 t/k0)^(−1/(c2ε − 1)),
    ε = ε0 (1 + (c2ε − 1) ε0 t/k0)^(−c2ε/(c2ε − 1)); the walls (k = ε = 0) only reach a few
    millimetres in 0.25 s. The partial density ρ0 cancels, so the layer decays alike."""
    sol = FVSolver(scenes.get("set4", KEPS + LAYER))
    tb = sol.fluid.turbulence
    k0, e0 = 1e-4, 1e-5
    tb.k[:], tb.epsilon[:] = k0, e0
    for _ in range(100):
        sol.step()
    assert _speeds(sol) < 1e-6  # still at rest
    c2 = tb.constants.c2_eps
    base = 1 + (c2 - 1) * sol.t * e0 / k0
    inner = (slice(5, 25), slice(3, 17))
    np.testing.assert_allclose(tb.k[inner], k0 * base ** (-1 / (c2 - 1)), rtol=1e-3)
    np.testing.assert_allclose(tb.epsilon[inner], e0 * base ** (-c2 / (c2 - 1)), rtol=1e-3)
    assert tb.k[0, 10] < 0.8 * tb.k[15, 10]  # the wall cells lose k to the wall


def test_drag_work_produces_turbulence_in_a_settling_suspension():
    """In the uniform settling suspension (no shear) the only production is the drag work
    W = K w² (2.45–2.46), constant once the slip is terminal, so in the core
    dk/dt = W/ρ0 − ε and dε/dt = (ε/k)(c1ε W/ρ0 − c2ε ε), ρ0 = c0 γ0: integrated from the
    solver's k, ε at 50 ms, it must give the solver's at 250 ms (first order in Δt)."""
    from scipy.integrate import solve_ivp

    c = 0.05
    s = _suspension("set6", c, "physics.fluid=k-epsilon")
    sp_, fl = s.species[0], s.fluid
    reduced = c * (1 - c) * (sp_.density - fl.density) * G
    w = brentq(lambda x: drag_function(c, 1 - c, x, sp_.diameter, fl.density, fl.viscosity) * x
               - reduced, 1e-8, 1.0)
    work = reduced * w
    rho0 = (1 - c) * fl.density
    sol = FVSolver(s)
    tb, cst = sol.fluid.turbulence, sol.fluid.turbulence.constants
    core = (slice(2, 8), slice(12, 22))
    for _ in range(20):
        sol.step()
    t1, start = sol.t, [tb.k[core].mean(), tb.epsilon[core].mean()]
    for _ in range(80):
        sol.step()

    def rates(_t, y):
        k, e = y
        return [work / rho0 - e, e / k * (cst.c1_eps * work / rho0 - cst.c2_eps * e)]

    ode = solve_ivp(rates, (t1, sol.t), start, rtol=1e-10, atol=1e-14)
    assert tb.k[core].mean() == pytest.approx(ode.y[0, -1], rel=1e-2)
    assert tb.epsilon[core].mean() == pytest.approx(ode.y[1, -1], rel=3e-2)
    assert tb.k[core].mean() > 1000 * K_SEED  # produced, not seeded


def test_dam_break_with_k_epsilon_runs_and_conserves(tmp_path):
    import pyvista

    s = scenes.get("set4", KEPS + DAM + ["time.t_end=0.25", "time.output_interval=0.125"])
    sol = FVSolver(s)
    res = run(s, backend="fv", out=tmp_path, solver=sol)
    assert res.status == "completed" and res.summary["steps_not_converged"] == 0
    assert res.summary["mass_drift_rel"] < 1e-12 and res.summary["c_overshoot_max"] <= 0.0
    tb = sol.fluid.turbulence
    mu_t = tb.eddy_viscosity(sol.c)
    assert np.all(tb.k >= 0) and np.all(tb.epsilon >= 0) and np.all(np.isfinite(mu_t))
    assert tb.k.max() > 1e3 * K_SEED  # the collapse produced turbulence
    gr = sol.grid
    assert res.summary["dofs"] == 3 * gr.n_cells + 2 * (gr.n_u + gr.n_v) + 2 * gr.n_cells
    img = pyvista.read(str(tmp_path / "fields" / "fields_00002.vti"))
    for name in ("k", "epsilon", "mu_t"):
        assert name in img.cell_data
