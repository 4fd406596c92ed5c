"""The UFL and NumPy versions of every closure agree at the same points.

One table of closures is written once and evaluated twice: with ``xp=UFL`` on DOLFINx
Functions (P1 scalar and vector fields, a P2 velocity for the gradients, a Constant diameter),
interpolated into a blocked P1 space at its interpolation points (the mesh vertices), and with
``xp=NP`` on the analytic field values at the same points. The fields vanish on parts of the
boundary (slip, k, ε, pressure) so the guards are exercised in generated code too.
"""

from __future__ import annotations

import basix.ufl
import numpy as np
import pytest
import ufl

from femgran.closures import NP, UFL, drag, kinetic, packing, turbulence

D_SMALL, D_LARGE = 2e-4, 3e-3
FLUID = {"fluid_density": 1000.0, "fluid_viscosity": 1e-3}


def c_solid(x):
    return 0.05 + 0.5 * x[0] + 0.013 * x[1]


def c_small(x):
    return 0.013 + 0.31 * x[0]


def c_large(x):
    return 0.33 + 0.31 * x[1]


def slip(x):
    return 0.2 * x[0] * x[1]


def k_field(x):
    return 0.01 * x[0] ** 2


def eps_field(x):
    return 0.02 * x[0] * x[1]


def pressure(x):
    return 1000.0 * x[1]


def velocity(x):
    """A quadratic velocity, represented exactly in P2."""
    return np.stack(
        [
            0.3 * x[0] ** 2 + 0.7 * x[1] ** 2 - 0.4 * x[0] * x[1],
            0.2 * x[0] * x[1] - 0.5 * x[1] ** 2 + 0.6 * x[0],
        ]
    )


def velocity_gradient(x):
    """∂u_i/∂x_j of :func:`velocity`, shape (n, 2, 2)."""
    grad = np.empty((x.shape[1], 2, 2))
    grad[:, 0, 0] = 0.6 * x[0] - 0.4 * x[1]
    grad[:, 0, 1] = 1.4 * x[1] - 0.4 * x[0]
    grad[:, 1, 0] = 0.2 * x[1] + 0.6
    grad[:, 1, 1] = 0.2 * x[0] - x[1]
    return grad


def fluid_velocity(x):
    return np.stack([0.1 + 0.2 * x[0], -0.3 * x[1]])


def solid_velocity(x):
    return np.stack([0.05 * x[0], np.zeros_like(x[0])])


def closure_table(xp, f, diameter):
    """Every closure under test, written once for both array languages."""
    c, c1, c2 = f["c"], f["c1"], f["c2"]
    one, zero = 1.0, 0.0
    re_d = drag.particle_reynolds_number(1 - c, f["slip"], diameter, **FLUID, xp=xp)
    rate = kinetic.shear_rate(f["grad_u"], xp=xp)
    temperature = kinetic.granular_temperature(rate, diameter, xp=xp)
    mu_t = turbulence.eddy_viscosity(1000.0 * (1 - c), f["k"], f["eps"], xp=xp)
    prod = turbulence.shear_production(mu_t, f["grad_u"], xp=xp)
    k_drag = drag.drag_function(c, 1 - c, f["slip"], diameter, **FLUID, xp=xp)
    work = drag.drag_work([k_drag], [f["slip"]], xp=xp)
    inertial = kinetic.inertial_number(rate, f["p"], diameter, 2500.0, xp=xp)
    table = {
        "Re_d": re_d,
        "C_D": drag.drag_coefficient(re_d, xp=xp),
        "zeta": drag.di_felice_exponent(re_d, xp=xp),
        "K": k_drag,
        "K_small": drag.drag_function(c1, 1 - c1 - c2, f["slip"], D_SMALL, **FLUID, xp=xp),
        "K0": drag.viscous_drag_limit(c, 1 - c, diameter, **FLUID, xp=xp),
        "slip_speed": drag.slip_speed(f["u0"], f["u1"], xp=xp),
        "drag_work": work,
        "X2": packing.large_fraction(c1, c2, xp=xp),
        "c_star_007": packing.mixture_packing(0.067, packing.large_fraction(c1, c2, xp=xp), xp=xp),
        "c_star_023": packing.mixture_packing(0.233, packing.large_fraction(c1, c2, xp=xp), xp=xp),
        "eta": packing.sieving_factor(c1, c2, 0.067, xp=xp),
        "c1_star": packing.species_packing_limits(c1, c2, 0.233, xp=xp)[0],
        "c2_star": packing.species_packing_limits(c1, c2, 0.233, xp=xp)[1],
        "small_packed_007": xp.where(packing.small_packed(c1, c2, 0.067, xp=xp), one, zero),
        "small_packed_023": xp.where(packing.small_packed(c1, c2, 0.233, xp=xp), one, zero),
        "large_packed_007": xp.where(packing.large_packed(c1, c2, 0.067, xp=xp), one, zero),
        "g": kinetic.radial_distribution(c, xp=xp),
        "shear_rate": rate,
        "shear_rate_dev": kinetic.collisional_shear_rate(f["grad_u"], "deviatoric", xp=xp),
        "p_c": kinetic.collisional_pressure(c, temperature, 2500.0, 0.95, xp=xp),
        "mu_c": kinetic.collisional_viscosity(c, temperature, diameter, 2500.0, 0.95, xp=xp),
        "I": inertial,
        "mu_I": kinetic.mu_of_i(inertial, 0.49, 0.26, 0.279, xp=xp),
        "eta_visc": kinetic.regularised_viscosity(
            0.49,
            f["p"],
            rate,
            kinetic.viscosity_floor(1500.0, diameter, xp=xp),
            1e3,
            1e-3,
            xp=xp,
        ),
        "mu_T": mu_t,
        "P_shear": prod,
        "k_coeff": turbulence.k_source(1000.0, f["k"], f["eps"], prod, work, xp=xp).coefficient,
        "eps_prod": turbulence.epsilon_source(
            1000.0, f["k"], f["eps"], prod, work, xp=xp
        ).production,
    }
    return table


@pytest.fixture(scope="module")
def evaluated():
    # DOLFINx is imported here, after femgran (imported above) has ordered MPI before it.
    from dolfinx import fem, mesh
    from mpi4py import MPI

    domain = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    scalar = fem.functionspace(domain, ("Lagrange", 1))
    vector = fem.functionspace(domain, ("Lagrange", 1, (2,)))
    quadratic = fem.functionspace(domain, ("Lagrange", 2, (2,)))

    def function(space, values):
        out = fem.Function(space)
        out.interpolate(values)
        return out

    u = function(quadratic, velocity)
    fields = {
        "c": function(scalar, c_solid),
        "c1": function(scalar, c_small),
        "c2": function(scalar, c_large),
        "slip": function(scalar, slip),
        "k": function(scalar, k_field),
        "eps": function(scalar, eps_field),
        "p": function(scalar, pressure),
        "grad_u": ufl.grad(u),
        "u0": function(vector, fluid_velocity),
        "u1": function(vector, solid_velocity),
    }
    diameter = fem.Constant(domain, D_LARGE)
    ufl_table = closure_table(UFL, fields, diameter)
    names = list(ufl_table)
    target = fem.functionspace(domain, ("Lagrange", 1, (len(names),)))
    expression = fem.Expression(
        ufl.as_vector([ufl_table[n] for n in names]), target.element.interpolation_points
    )
    result = fem.Function(target)
    result.interpolate(expression)
    ufl_values = result.x.array.reshape(-1, len(names))

    x = target.tabulate_dof_coordinates()[:, :2].T
    np_fields = {
        "c": c_solid(x),
        "c1": c_small(x),
        "c2": c_large(x),
        "slip": slip(x),
        "k": k_field(x),
        "eps": eps_field(x),
        "p": pressure(x),
        "grad_u": velocity_gradient(x),
        "u0": fluid_velocity(x).T,
        "u1": solid_velocity(x).T,
    }
    np_table = closure_table(NP, np_fields, D_LARGE)
    return names, ufl_values, np_table


def test_every_closure_agrees(evaluated):
    names, ufl_values, np_table = evaluated
    for i, name in enumerate(names):
        expected = np.broadcast_to(np_table[name], ufl_values[:, i].shape)
        assert np.all(np.isfinite(ufl_values[:, i])), name
        scale = max(float(np.max(np.abs(expected))), 1e-300)
        np.testing.assert_allclose(
            ufl_values[:, i], expected, rtol=1e-10, atol=1e-12 * scale, err_msg=name
        )


def test_the_comparison_exercises_both_sides_of_every_switch(evaluated):
    _, _, np_table = evaluated
    for name in ("small_packed_007", "small_packed_023", "large_packed_007"):
        assert set(np.unique(np_table[name])) == {0.0, 1.0}, name
    # Zero slip, k and ε on parts of the boundary (up to the rounding of the vertex coordinates).
    re_d, mu_t = np_table["Re_d"], np_table["mu_T"]
    assert np.min(re_d) < 1e-12 * np.max(re_d)
    assert np.min(mu_t) < 1e-12 * np.max(mu_t) and np.max(mu_t) > 0.0


def test_ufl_abs_of_abs_is_not_cyclic():
    # UFL's own abs(abs(e)) turns the inner Abs into its own operand; the shim must avoid it.
    x = ufl.SpatialCoordinate(ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,))))
    inner = UFL.abs(x[0] - 0.5)
    outer = UFL.abs(inner)
    assert outer.ufl_operands[0] is not outer
    assert str(outer) == str(inner)
