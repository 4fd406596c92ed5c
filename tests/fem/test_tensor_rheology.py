"""The frame-indifferent rheology on the FEM backend (DESIGN.md §2, §3.1 item 3): the tensor form
as an implicit viscous step, η = (c/c*) clip(μ p_η/|γ̇|_reg, η_min, η_max), with Coulomb walls as
a boundary term of the same law (femgran.fem.viscous).

η is loaded by p_η = max(p, ½ ρ|g|Δy (1 − c_above/c*)) (the LCP pressure, or the own weight of
a loose surface cell: femgran.fem.viscous.rheology_pressure) and its strain rate is that of the
grains' velocity (femgran.fem.viscous.ViscousStep.material_velocity); the walls are loaded by
the weight above, as the projection's.

Measured when these tests were written (1 cm cells, Δt = 2.5 ms unless stated):

- launched block on a flat bed, wall friction 22° below the internal 26°: deceleration 3.92
  m/s² against g tan 22° = 3.963; with the wall at 26° = φ the rigid slide is exactly at the
  bulk's yield and the block shears above its base (4.52 against 4.785, xfail below);
- a wall-to-wall layer under gravity tilted 20° (φ = 26°): creep below the bound derived in
  :func:`creep_bound`;
- a 20° heap (μ(I)): settling of the surface cells until 0.5 s (peak 5e-3 m/s), then at rest
  (2e-4 m/s); loaded by p alone it slides (0.4 m/s);
- strain of a rigid rotation 4e-12 1/s (round-off), of a simple shear γ̇: exactly γ̇/2;
- μ(I) in the creeping 20° layer: I ≪ I0 (printed), μ within 0.1 % of tan φ;
- frictionless dam break with the floor η_min = 0.77 Pa s: u_F within 10 % of √(2 g h0) and
  within 2 % of the projection scheme's;
- the dry a = 2 μ(I) column at 2 cm: front at 0.304 m at t = 0.4 s (0.148 m with the viscosity
  loaded by the overburden, which holds the column).

Found, not asserted: the same wall-to-wall layer tilted 30° (above φ) reaches only 1.5e-2 m/s
and slows to 1e-3 m/s by 0.4 s with the tensor form (the thesis form slides, > 0.05 m/s); a
free-standing block on a 20° bed is no static case (its downhill face fails and flows).
"""

import math
import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks
from _rungs import bounds_and_mass, min_c
from test_friction import _block, _mean_velocity, _unit_x, friction_layer
from test_ladder import dam_break, layer

from femgran import scenes
from femgran.closures import kinetic
from femgran.fem.solver import FEMSolver
from femgran.run import run

G = 9.81
TAN26 = math.tan(math.radians(26.0))
TENSOR = ["physics.coulomb=tensor", "numerics.fem.friction=regularised"]


def test_tensor_scenes_build_the_viscous_step_and_the_default_is_unchanged():
    base = [
        "physics.fluid=none",
        "physics.collisions=false",
        "initial.aspect_ratio=1",
        "geometry.length=0.4",
        "numerics.fem.h=0.02",
    ]
    default = FEMSolver(scenes.get("set1", base))
    assert default.viscous is None and default.describe()["friction"] == "projection"
    tensor = FEMSolver(scenes.get("set1", base + TENSOR))
    assert tensor.friction is None and tensor.describe()["friction"] == "regularised"
    assert tensor.viscous.ksp.getOptionsPrefix() == "femgran_rheology_"
    # the grain-scale floor ρ √g d^1.5 for 3 mm beads at c* = 0.6: ≈ 0.77 Pa s
    assert tensor.viscous.prm["eta_min"] == pytest.approx(0.772, rel=1e-3)
    given = FEMSolver(scenes.get("set1", base + TENSOR + ["numerics.fem.viscosity_floor=0.1"]))
    assert given.viscous.prm["eta_min"] == 0.1


def _launched_block_deceleration(*extra) -> float:
    sol = _block(*TENSOR, *extra)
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
    bounds_and_mass(sol)
    return decel


def test_launched_block_decelerates_at_g_tan_phi_wall_with_coulomb_bed():
    """(1) Rigid sliding on a bed weaker than the bulk: the bed's Coulomb term brakes."""
    decel = _launched_block_deceleration("boundary.wall_friction_angle=22")
    expected = G * math.tan(math.radians(22.0))
    print(f"\nblock deceleration {decel:.4f} m/s² (g tan 22° = {expected:.4f})")
    assert decel == pytest.approx(expected, rel=0.05)


@pytest.mark.xfail(
    strict=True,
    reason="bed friction = bulk friction: the regularised bulk at"
    " yield shears above the base (measured 4.52 against 4.785 m/s²)",
)
def test_launched_block_with_bed_as_rough_as_the_bulk_slides_rigidly():
    """(1b) With φ_wall = φ the rigid slide needs the bulk exactly at its yield stress.

    The block's top row loosens (c ≈ 0.995 c*, p = 0), so p at the base is ≈ 0.85 of the
    weight and the regularised bulk shears there. Passed (4.77) when η was loaded by the
    overburden, which holds the collapsing column (module docs).
    """
    decel = _launched_block_deceleration()
    print(f"\nblock deceleration {decel:.4f} m/s² (g tan φ = {G * TAN26:.4f})")
    assert decel == pytest.approx(G * TAN26, rel=0.05)


@pytest.mark.parametrize("form", ["tensor", "thesis"])
def test_launched_block_on_a_no_slip_bed_decelerates_at_the_bulk_friction(form):
    """(1c) ``boundary.solid_wall = no-slip``: the bed is sheared by the bulk law (η of μ p).

    A rigid block launched at 1 m/s over a no-slip bed shears in its bottom half cell, where
    the traction is the bulk's, η(γ̇_w) γ̇_w ≈ μ p_w: it decelerates near g tan φ, as on a
    Coulomb bed of the bulk's φ (1b), and far from the free slide of a bed without friction.
    The thesis's component form (``physics.coulomb=thesis``) has the same traction in this
    shear along the lab axes. Measured: tensor 4.45 m/s², thesis 4.54 m/s² (g tan φ =
    4.785; 4.51 on the Coulomb bed of 1b).
    """
    decel = _launched_block_deceleration(f"physics.coulomb={form}", "boundary.solid_wall=no-slip")
    print(f"\n{form} form, no-slip bed: block deceleration {decel:.4f} m/s²"
          f" (g tan φ = {G * TAN26:.4f})")
    assert decel == pytest.approx(G * TAN26, rel=0.10)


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


@pytest.mark.parametrize(
    "extra",
    [
        [],
        ["numerics.fem.viscosity_cap=1e6"],
        ["numerics.fem.sign_width=1e-2", "numerics.fem.viscosity_cap=1e6"],
    ],
)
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
    print(
        f"\n20° layer {extra}: peak {max(speeds):.2e} m/s, creep (last 0.1 s) {creep:.2e}"
        f" m/s, bound {bound:.2e} m/s"
    )
    assert creep < bound
    assert max(speeds) < 1e-2  # no slide: the transient stays an order below a slide
    bounds_and_mass(sol, c_min)


def test_strain_of_rigid_rotation_is_zero_and_of_simple_shear_is_the_rate():
    """(3) Frame indifference of the discrete strain, and τ = η γ̇ in simple shear."""
    from dolfinx import fem

    sol = FEMSolver(
        scenes.get(
            "set1",
            [
                "physics.fluid=none",
                "physics.collisions=false",
                *TENSOR,
                "initial.x0=0.05",
                "initial.h0=0.03",
                "geometry.length=0.1",
                "geometry.height=0.06",
                "numerics.fem.h=0.01",
            ],
        )
    )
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


@pytest.mark.parametrize("rheology", ["coulomb", "mu_i"])
def test_viscous_operator_in_simple_shear_gives_shear_stress_mu_p(rheology):
    """(3a) The assembled operator's shear stress in a simple shear is μ p, no factor 2 off.

    u = (γ̇ y, 0) in a packed box with a hydrostatic p(y), the walls' Coulomb term off: the
    force K(η)U on the vertical-facet dofs two rows and one column from the walls must be
    −∂τ_xy/∂y ∫ x̂·φ_e with τ_xy(y) = μ p(y) γ̇/√(γ̇² + δ²) at the vertex rows above and below
    the facet (μ = tan φ, or μ(I(γ̇, p)) with I = d γ̇/√(p/ρs)): τ = 2ηD with η = μ p/|γ̇|_reg
    and |γ̇| = γ̇ in simple shear, as the peer solver's η = μ p/(√2 |D|), |D| = √(D:D). A
    factor 2 in the strain rate or in η would put the force off by √2 or 2. Measured: equal
    within 5.5e-12 (both laws).
    """
    import dolfinx
    import ufl
    from dolfinx import fem

    sol = FEMSolver(
        scenes.get(
            "set1",
            [
                "physics.fluid=none",
                "physics.collisions=false",
                *TENSOR,
                f"physics.rheology={rheology}",
                "initial.x0=0.05",
                "initial.h0=0.03",
                "geometry.length=0.1",
                "geometry.height=0.06",
                "numerics.fem.h=0.01",
            ],
        )
    )
    sol.set_fractions(lambda x, y: sol.c_star + 0.0 * x)  # packed everywhere: fill 1
    vs, prm = sol.viscous, sol.viscous.prm
    prm["mu_wall"] = 0.0  # the bulk stress alone
    rate, top, dy, nv = 2.0, 0.06, 0.01, sol._nv
    rho_g = sol.gamma * sol.c_star * G

    def pressure(y):
        return rho_g * (top - y) + 50.0

    def shear_stress(y):
        mu = prm["mu_s"]
        if rheology == "mu_i":
            i = kinetic.inertial_number(rate, pressure(y), prm["diameter"], prm["grain_density"])
            mu = kinetic.mu_of_i(i, prm["mu_s"], prm["dmu"], prm["i0"])
        return mu * pressure(y) * rate / math.sqrt(rate**2 + prm["delta"] ** 2)

    def rt(field):
        f = fem.Function(sol.V)
        f.interpolate(field)
        return f

    u = rt(lambda x: np.vstack([rate * x[1], np.zeros_like(x[0])]))
    u.x.array[:] *= sol.inner
    c = sol.c.x.array[: sol._nq].copy()
    p = pressure(sol._xc[:, 1])
    vs.update(u, p, c, np.zeros_like(p), np.zeros(nv))
    assert prm["eta_min"] < vs.last["eta_cell_max"] < prm["eta_max"]
    K = vs.energy_matrix()
    force = K.createVecLeft()
    K.mult(u.x.petsc_vec, force)
    force = force.getArray(readonly=True)
    v = ufl.TestFunction(sol.V)
    load = fem.assemble_vector(fem.form(ufl.dot(ufl.as_vector((1.0, 0.0)), v) * ufl.dx))
    load.scatter_reverse(dolfinx.la.InsertMode.add)
    load = load.array[:nv]
    # the vertical facets (flux of x̂ = ±Δy) and their centres
    ax = rt(lambda x: np.vstack([np.ones_like(x[0]), np.zeros_like(x[0])])).x.array[:nv]
    vertical = np.abs(ax) > 0.5 * dy
    safe = np.where(vertical, ax, 1.0)
    yc = rt(lambda x: np.vstack([x[1], np.zeros_like(x[0])])).x.array[:nv] / safe
    xc = rt(lambda x: np.vstack([x[0], np.zeros_like(x[0])])).x.array[:nv] / safe
    # rows whose vertices and their cells' vertices are off the walls (wall dofs dropped)
    far = vertical & (yc > 0.02) & (yc < 0.04) & (xc > 0.015) & (xc < 0.085)
    assert far.sum() == 14
    expected = -(shear_stress(yc + dy / 2) - shear_stress(yc - dy / 2)) / dy * load
    print(
        f"\nsimple shear ({rheology}): force {force[far].min():.4f} ..."
        f" {force[far].max():.4f}, expected {expected[far].min():.4f} ..."
        f" {expected[far].max():.4f}, relative error"
        f" {np.abs(force[far] / expected[far] - 1).max():.1e}"
    )
    assert np.abs(expected[far]).min() > 10.0  # the body force of the stress gradient
    np.testing.assert_allclose(force[far], expected[far], rtol=1e-9)


def test_material_velocity_extrapolates_across_empty_facets_only():
    """(3b) The strain rate of η sees the grains' velocity, not that of empty-sided facets."""
    from dolfinx import fem

    sol = FEMSolver(
        scenes.get(
            "set1",
            [
                "physics.fluid=none",
                "physics.collisions=false",
                *TENSOR,
                "initial.x0=0.1",
                "initial.h0=0.03",
                "geometry.length=0.1",
                "geometry.height=0.06",
                "numerics.fem.h=0.01",
            ],
        )
    )
    vs = sol.viscous
    u = fem.Function(sol.V)
    u.interpolate(lambda x: np.vstack([np.zeros_like(x[0]), -2.0 * x[1]]))  # u_y = −2y
    u.x.array[:] *= sol.inner
    c = sol.c.x.array[: sol._nq].copy()  # packed up to y = 0.03 m, empty above
    um = vs.material_velocity(u, c).x.array
    _, ey = _unit_x(sol), _unit_y(sol)
    horizontal = ey != 0
    y_facet = _facet_y(sol)
    inside = horizontal & (y_facet < 0.025) & (sol.inner > 0)
    top = horizontal & np.isclose(y_facet, 0.03)
    np.testing.assert_allclose(um[inside], u.x.array[inside], rtol=1e-12)  # equal fills
    # the facet between the top packed row and the empty row above takes the velocity of the
    # packed cell's bottom facet (y = 0.02 m): −0.04 m/s instead of −0.06 m/s
    np.testing.assert_allclose(um[top] / ey[top], -0.04, rtol=1e-9)  # mesh round-off
    np.testing.assert_allclose(u.x.array[top] / ey[top], -0.06, rtol=1e-9)


def _unit_y(sol):
    from dolfinx import fem

    f = fem.Function(sol.V)
    f.interpolate(lambda x: np.vstack([np.zeros_like(x[0]), np.ones_like(x[0])]))
    return f.x.array.copy()


def _facet_y(sol):
    """Height (m) of every horizontal facet (NaN on vertical ones)."""
    from dolfinx import fem

    f = fem.Function(sol.V)
    f.interpolate(lambda x: np.vstack([np.zeros_like(x[0]), x[1]]))
    ey = _unit_y(sol)
    return np.where(ey != 0, f.x.array / np.where(ey != 0, ey, 1.0), np.nan)


def test_packed_pile_rests_with_hydrostatic_pressure():
    """(3c) Rung 1 in the tensor μ(I) form: a packed layer rests, p hydrostatic within 3 %."""
    sol = FEMSolver(layer("physics.friction=true", *TENSOR, "physics.rheology=mu_i"))
    for _ in range(200):  # 0.5 s
        sol.step()
    y = sol._xc[:, 1]
    p = sol.p.x.array[: sol._nq]
    packed = sol.c.x.array[: sol._nq] >= 0.99 * sol.c_star
    exact = sol.c_star * sol.gamma * G * (0.1 - y)
    print(
        f"\npile: speed {sol.max_speed():.2e} m/s, p error"
        f" {np.abs(p[packed] / exact[packed] - 1).max():.2e}"
    )
    assert sol.max_speed() < 1e-3
    assert packed.sum() == 300
    np.testing.assert_allclose(p[packed], exact[packed], rtol=0.03)
    bounds_and_mass(sol)


def _heap(slope_deg: float, h: float = 0.01, *extra):
    """A packed heap of surface slope θ in the middle of a 0.6 m box (cut cells part filled)."""
    sol = FEMSolver(
        scenes.get(
            "set1",
            [
                "physics.fluid=none",
                "physics.collisions=false",
                *TENSOR,
                "physics.rheology=mu_i",
                "numerics.fem.dt=0.0025",
                "initial.x0=0.1",
                "initial.h0=0.05",
                "initial.concentration=0.01",
                "geometry.length=0.6",
                "geometry.height=0.2",
                f"numerics.fem.h={h}",
                *extra,
            ],
        )
    )

    def fraction(x, y):
        top = 0.06 - np.abs(x - 0.3) * math.tan(math.radians(slope_deg))
        return sol.c_star * np.clip((top - (y - h / 2)) / h, 0.0, 1.0)

    sol.set_fractions(fraction)
    return sol


@pytest.mark.parametrize("wall", ["coulomb", "no-slip"])
def test_heap_below_the_friction_angle_comes_to_rest(wall):
    """(3d) A 20° heap (φ = 26°): its surface cells settle, then it rests, without sliding.

    On Coulomb walls and on no-slip walls sheared by the bulk law (1c).
    """
    sol = _heap(20.0, 0.01, f"boundary.solid_wall={wall}")
    c_min, speeds = min_c(sol), []
    for _ in range(320):  # 0.8 s
        sol.step()
        speeds.append(sol.max_speed())
        c_min = min(c_min, min_c(sol))
    late = float(np.mean(speeds[-40:]))
    print(f"\n20° heap ({wall} walls): peak {max(speeds):.2e} m/s, last 0.1 s {late:.2e} m/s")
    assert late < 1e-3
    assert max(speeds) < 1e-2  # settling of surface cells, no slide
    bounds_and_mass(sol, c_min)


def column(*extra: str):
    """The dry a = 2 column of the rungs (x0 = 0.1 m, 0.8 m channel, Δt = 1 ms, no collisions).

    ``extra``: the law and further overrides (the mesh size and the end time).
    """
    return scenes.get(
        "set1",
        [
            "physics.fluid=none",
            "physics.collisions=false",
            "initial.aspect_ratio=2",
            "initial.x0=0.1",
            "geometry.length=0.8",
            "numerics.fem.dt=0.001",
            "output.paraview=false",
            "output.png=false",
            *extra,
        ],
    )


def mu_i_column(*extra: str):
    """The column of the μ(I) rung: the tensor form with μ(I); ``extra`` as :func:`column`."""
    return column(*TENSOR, "physics.rheology=mu_i", *extra)


def test_mu_of_i_column_fails_and_spreads_at_2_cm():
    """(3e) The trend of the rung at 2 cm: the a = 2 column fails (front beyond 2.5 x0).

    Measured: front at 0.304 m at t = 0.4 s; 0.148 m when η was loaded by max(p, overburden)
    (the column stood on the normal components of its friction, see
    :func:`femgran.fem.viscous.rheology_pressure`).
    """
    s = mu_i_column("numerics.fem.h=0.02", "time.t_end=0.4")
    res = run(s, backend="fem")
    assert res.status == "completed"
    front = res.summary["x_front_final"]
    print(f"\ncolumn at 2 cm: front {front:.4f} m at 0.4 s")
    assert front > 0.25
    assert res.summary["mass_drift_rel"] < 1e-8
    assert res.summary["c_overshoot_max"] <= 1e-3 * s.species[0].packing


def test_mu_of_i_tends_to_tan_phi_in_slow_creep():
    """(4) μ(I) → μs = tan φ as I → 0: the creeping 20° layer runs at I ≪ I0."""
    sol = FEMSolver(friction_layer("geometry.gravity_angle=20", *TENSOR, "physics.rheology=mu_i"))
    for _ in range(120):
        sol.step()
    vs = sol.viscous
    d_cell, _ = vs.strains(sol.u)
    p = sol._friction_pressure(sol.p.x.array[: sol._nq])
    packed = sol.c.x.array[: sol._nq] > 0.99 * sol.c_star
    rate = kinetic.shear_rate(d_cell[packed])
    i_num = kinetic.inertial_number(rate, p[packed], vs.prm["diameter"], sol.gamma)
    mu = kinetic.mu_of_i(i_num, vs.prm["mu_s"], vs.prm["dmu"], vs.prm["i0"])
    print(
        f"\nμ(I) creep: speed {sol.max_speed():.2e} m/s, I max {i_num.max():.2e},"
        f" μ max {mu.max():.5f} (tan φ = {TAN26:.5f})"
    )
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
    print(
        f"\nfrictionless u_F: projection {out['projection']:.3f}, tensor + η_min"
        f" {out['tensor']:.3f}, √(2gh0) = {free:.3f} m/s"
    )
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
    """(6) Serial and mpiexec -n 2 agree on a short μ(I) collapse (20 steps, 1 cm cells).

    Compared: the mass to round-off and the front position to 1e-5 m (measured 1.5e-6 m; it
    moves 1.5 cm in these steps, a wrong ghost value moves it by a cell). Not compared to
    solver tolerance any more: p_max and the kinetic energy, since η is loaded by the
    packing pressure p (:func:`femgran.fem.viscous.rheology_pressure`), η ∝ p/|γ̇|_reg feeds
    the round-off of the direct solves back through p in the near-static zones. Measured
    serial PETSc LU against serial MUMPS (one rank, same code): p_max 4e-4, kinetic energy
    1.7e-4, front 5e-6 m apart after 20 steps; serial against 2 ranks: 7.8e-4, 5.5e-4,
    1.5e-6 m; after 100 steps both pairs ≈ 4 % in p_max and 1–2.5e-4 m in the front. (With η
    loaded by the overburden they agreed to 1e-14 over 20 steps.)
    """
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    serial = _run_script(tmp_path, 1)
    parallel = _run_script(tmp_path, 2)
    assert len(parallel) == len(serial) == 4
    for a, b in zip(serial, parallel):
        assert b["mass"] == pytest.approx(a["mass"], rel=1e-12)
        assert b["front"] == pytest.approx(a["front"], abs=1e-5)
    assert serial[-1]["front"] > 0.11  # the column has started to fail


#: The peer's μ(I) and bed as inferred in the rung below: Lagrée, Staron and Popinet's (2011)
#: μs = 0.32 (as the species' φ), Δμ = 0.28, I0 = 0.4, and a no-slip bed.
PEER = [
    f"species[0].friction_angle={math.degrees(math.atan(0.32)):.4f}",
    "physics.mu_i.dmu=0.28",
    "physics.mu_i.i0=0.4",
    "boundary.solid_wall=no-slip",
]


@pytest.mark.slow
def test_mu_of_i_runout_approaches_the_peer_solver_under_refinement():
    """(7) The a = 2 dry column with μ(I) and the grain-scale floor at h = 2, 1, 0.5 cm.

    The rung (DESIGN.md §3.1): the runout converges toward the established incompressible
    solver's 3.89 x0 on identical physics (a prototype of this scheme reached 3.64 / 3.76 /
    3.80 x0 at 1 / 0.5 / 0.25 cm).

    The physics of the peer (and of the prototype) is inferred, :data:`PEER`: μ(I) ≥ μs, so
    with μs = tan φ = tan 26° μ(I) cannot run out farther than the constant friction tan φ
    (femgran: 2.58 against 2.88 x0 at 1 cm), yet the peer's μ(I) ran out farther than its
    constant friction (3.89 against 3.45), the prototype's too (3.64 against 3.05); the peer's
    bed is no-slip with the bulk μ(I). With the bed sheared by the bulk law
    (``boundary.solid_wall=no-slip``) femgran's constant friction ran out 3.07 x0 at 1 cm (the
    prototype's 3.05) and Lagrée et al.'s μ(I), the Gerris column collapses', 3.61 (the
    prototype's 3.64). The femgran.fem.viscous module docs have the measurements of every
    candidate difference, with the command.

    Measured (Δt = 1 ms, t = 1 s): runout 3.53 / 3.60 / 3.67 x0 at 2 / 1 / 0.5 cm (+0.08, then
    +0.07 x0 per halving; 5.7 % below the peer at 0.5 cm), u_F 0.90 / 1.10 / 1.14 m/s, the front
    at rest from ≈ 0.6 s as the peer's (0.60–0.63 s), surface cells still settling at 1 s (no
    time to rest); 21 / 61 / 231 s per run (loaded). Rerun 2026-12-13 with a third halving:
    3.51 / 3.60 / 3.67 / 3.74 x0 at 2 / 1 / 0.5 / 0.25 cm (+0.089, +0.069, +0.067), u_F 0.90 /
    1.10 / 1.139 / 1.138 m/s, the front curves 0.083, 0.044, 0.038 h0 apart (0.25 cm: 44 min,
    beside another job; not a test). The same parameters on Coulomb walls:
    3.45 / 4.34 x0 at 2 / 1 cm. With the scene's μ(I) (μs = tan 26°,
    Δμ = 0.26, I0 = 0.279) and Coulomb walls (this test before): 2.40 / 2.58 / 2.89 x0, u_F
    0.64 / 0.82 / 0.98 m/s, 26 % below the peer and not converged (+0.18, +0.31 x0 per halving;
    the 2.92 x0 at 1 cm written here before is not reproduced on d89f4f0 nor on ae12ee8, which
    wrote it). Before that (η loaded by max(p, overburden)): 2.06 / 1.89 / 1.96 x0.
    """
    out = []
    for h in (0.02, 0.01, 0.005):
        s = mu_i_column(*PEER, f"numerics.fem.h={h}", "time.t_end=1.0")
        res = run(s, backend="fem")
        assert res.status == "completed"
        sm = res.summary
        out.append((h, sm["runout"], sm["front_speed_max"], sm["time_to_rest"]))
        print(
            f"\nh = {h} m: runout {sm['runout']:.3f} x0, u_F {sm['front_speed_max']:.3f} m/s,"
            f" rest at {sm['time_to_rest']} s, wall {sm['wall_time_s']:.0f} s"
        )
    runouts = [r for _, r, _, _ in out]
    assert abs(runouts[2] - runouts[1]) < abs(runouts[1] - runouts[0])
    assert runouts[2] == pytest.approx(3.89, rel=0.10)



#: The thesis's Coulomb law on the column of the μ(I) rung in its own scheme (the friction
#: projection, Coulomb walls) with the donor inflow rule (without it a dilute sheet on the
#: deposit, the packed rule's defect, moves the late front: FEM 4.37 against FV 3.85 x0 at 1 cm,
#: t = 1 s; with it both come to rest with the same front). The lab-frame viscous step with the
#: grain-scale floor and a no-slip bed (the terms with which the μ(I) rung converges) is measured
#: in the docstring, not tested: its runout changes by the same 0.145 x0 at both halvings, so
#: "less at each halving" would be decided by round-off.
THESIS_LAW = {
    "projection-donor": ["numerics.fem.friction=projection", "numerics.fem.inflow=donor"],
}


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="rung 10 fails for the thesis's rate-independent Coulomb law: the runout grows by"
    " as much or more at every halving (measured in the docstring)",
)
@pytest.mark.parametrize("variant", list(THESIS_LAW))
def test_thesis_coulomb_runout_converges_under_refinement(variant):
    """Rung 10 for the thesis's Coulomb law (τ_ij = s_ij p tan φ, φ = 26°) on the a = 2 dry
    column of the μ(I) rung (Δt = 1 ms, to t = 1 s or rest) at h = 2, 1, 0.5 cm: the runout
    must change by less at each halving, as the μ(I) rung's does.

    Measured (2026-12-13, ``femgran run set1 --backend fem --set physics.fluid=none --set
    physics.collisions=false --set physics.coulomb=thesis --set initial.aspect_ratio=2 --set
    initial.x0=0.1 --set geometry.length=0.8 --set numerics.fem.dt=0.001 --set time.t_end=1.0
    --set numerics.fem.h=H`` plus the variant's ``--set``), runout in x0 at h = 2 / 1 / 0.5 cm:

    - projection-donor: 2.83 / 3.84 / 4.92 (+1.01, +1.08), at rest at 0.575 / 0.65 / 0.675 s,
      the front curves 0.51 then 0.54 h0 apart; the FV reference the same to the digits
      printed (``--backend fv --set numerics.fv.inflow=donor --set numerics.fv.dx=H``), which
      at 0.25 cm stops at t = 0.065 s (its friction projection not converged, KKT error 2e-6);
    - the viscous step, ``--set numerics.fem.friction=regularised --set
      boundary.solid_wall=no-slip``: 3.777 / 3.922 / 4.067 (+0.145, +0.145), not at rest at
      1 s; its front curves 0.109 then 0.079 h0 apart (μ(I): 0.083, 0.044). With the UFL
      transport assembly (the same operators to 5e-16) 3.765 / 3.911 / 4.069: the viscous
      variants move by about 0.01 x0 with round-off.

    The packed inflow rule's projection: 2.87 / 4.37 / 5.05 at t = 1 s, not at rest (the sheet
    above). With the thesis's collisional stress (FV, packed rule): 3.05 / 3.83, and at 0.5 cm
    a burst in the resting deposit stops the run at 0.646 s (energy check; 4.73 then).
    """
    out = []
    for h in (0.02, 0.01, 0.005):
        s = column("physics.coulomb=thesis", *THESIS_LAW[variant], f"numerics.fem.h={h}",
                   "time.t_end=1.0")
        res = run(s, backend="fem")
        assert res.status == "completed"
        out.append(res.summary["runout"])
        print(f"\n{variant}, h = {h} m: runout {out[-1]:.3f} x0")
    assert abs(out[2] - out[1]) < abs(out[1] - out[0])
