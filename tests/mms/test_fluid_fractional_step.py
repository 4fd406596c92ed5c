"""Issue 4, rung 6: the fluid part alone, by the method of manufactured solutions.

The fractional-step fluid momentum of :class:`femgran.fem.fluid.FractionalStepFluid`
(Oseen-linearised upwind convection, interior-penalty viscosity, incremental pressure
correction with backward Euler) on femgran's unstructured triangular channel
(``geometry.mesh = "unstructured"``, frontal-Delaunay, no refinement), 1 m × 0.5 m, with no-slip
walls.

The generator (below, the manufactured solution and its forcing, written in UFL so that the
forcing is differentiated exactly): a stream function vanishing with its gradient on the walls,

    ψ = A sin²(πx/L) sin²(πy/H),   u = g(t) (∂ψ/∂y, −∂ψ/∂x),   p = g_p(t) P cos(πx/L) cos(πy/H),
    f = ρ g′ u_s + ρ g² (u_s·∇) u_s − μ g Δu_s + ∇p   (u_s the shape of u),

ρ = 1000 kg/m³, μ = 1 Pa s, A = 0.01 m²/s (|u| ≈ 0.06 m/s, Re ≈ 30), P = 10 Pa.

- **in h**: g = 1 + t, g_p = 1, so that backward Euler is exact in time and the incremental
  splitting has no pressure rate to lag; 5 steps of Δt = 10 ms on h = 10, 5, 2.5 cm (128, 486,
  1874 triangles). Expected for BDM1 / DG0: velocity O(h²) in L², pressure O(h). Measured:
  velocity errors 9.2e-4, 2.4e-4, 6.4e-5 (orders 1.96, 1.88), pressure 0.49, 0.25, 0.13
  (orders 0.94, 0.99). With lowest-order RT (RT1) in place of BDM1 the interior-penalty viscous
  form is not consistent (the gradient of an RT1 field in a triangle is a multiple of the
  identity): velocity orders 0.88, 0.74 and a pressure that does not converge (0.58, 0.50,
  0.57) — which is why the stated pair on triangles is BDM1 / DG0.
- **in Δt**: g = cos(2πt), g_p = 1 + sin(2πt) to T = 0.2 s on the 5 cm mesh with 20, 40, 80,
  160 steps; the orders from the differences of successive solutions (the spatial error, here
  larger than the temporal one, cancels). Expected: first order for both. Measured: velocity
  differences 3.1e-4, 1.6e-4, 7.9e-5 (orders 0.99, 1.00), pressure 2.1e-3, 1.1e-3, 5.8e-4
  (orders 0.95, 0.92; from 10 steps the first pressure order is 1.23, pre-asymptotic).

Every step leaves ∇·u = 0 in every cell to round-off (div BDM1 = DG0).
"""

import math

import numpy as np
import pytest
import ufl

from femgran import meshing, scenes
from femgran.fem.fluid import FractionalStepFluid

L, H = 1.0, 0.5
RHO, MU, A, P = 1000.0, 1.0, 0.01, 10.0
OMEGA = 2.0 * math.pi


# -- the generator --------------------------------------------------------------------------
def stream(x):
    """ψ (m²/s): zero with its gradient on the walls of [0, L] × [0, H]."""
    return A * ufl.sin(math.pi * x[0] / L) ** 2 * ufl.sin(math.pi * x[1] / H) ** 2


def u_shape(x):
    """(∂ψ/∂y, −∂ψ/∂x) (m/s): divergence-free, zero on the walls."""
    psi = stream(x)
    return ufl.as_vector((psi.dx(1), -psi.dx(0)))


def p_shape(x):
    """P cos(πx/L) cos(πy/H) (Pa): mean-free over the box."""
    return P * ufl.cos(math.pi * x[0] / L) * ufl.cos(math.pi * x[1] / H)


def manufactured(kind: str):
    """The exact u(x, t), p(x, t) and the forcing f(x, t) of the study ``kind``."""
    if kind == "space":
        def g(t):
            return 1.0 + t

        def dg(t):
            return 1.0 + 0.0 * t

        def gp(t):
            return 1.0 + 0.0 * t
    else:
        def g(t):
            return ufl.cos(OMEGA * t)

        def dg(t):
            return -OMEGA * ufl.sin(OMEGA * t)

        def gp(t):
            return 1.0 + ufl.sin(OMEGA * t)

    def u_exact(x, t):
        return g(t) * u_shape(x)

    def p_exact(x, t):
        return gp(t) * p_shape(x)

    def forcing(x, t):
        us = u_shape(x)
        return (RHO * dg(t) * us + RHO * g(t) ** 2 * ufl.dot(ufl.grad(us), us)
                - MU * g(t) * ufl.div(ufl.grad(us)) + ufl.grad(p_exact(x, t)))

    return u_exact, p_exact, forcing


# -- the runs -------------------------------------------------------------------------------
def channel(h: float):
    """femgran's unstructured channel, L × H, cell size h everywhere.

    Without the column's outline (``column_start = column_x0``): a fluid alone has no column,
    and the outline's constrained edges change the mesh. (Measured on the outline-following
    mesh of the same scene: the pressure's Δt orders 0.81 and 0.85 — still pre-asymptotic —
    against 1.0 ± 0.1 here; the h orders pass on both meshes.)
    """
    import dataclasses

    import dolfinx
    from mpi4py import MPI

    s = scenes.get("set4", ["geometry.mesh=unstructured", f"geometry.length={L}",
                            f"geometry.height={H}", "geometry.refine=1", "initial.x0=0.4",
                            "initial.h0=0.3", f"numerics.fem.h={h}"])
    spec = meshing.channel_spec(s)
    spec = dataclasses.replace(spec, column_start=spec.column_x0)
    return meshing.create_mesh(spec, MPI.COMM_WORLD,
                               ghost_mode=dolfinx.mesh.GhostMode.shared_facet).mesh


def simulate(mesh, dt: float, steps: int, kind: str, element: str = "bdm"):
    """Run from the interpolated exact state at t = 0; returns the solver and the exact fields."""
    from dolfinx import fem

    u_exact, p_exact, forcing = manufactured(kind)
    fl = FractionalStepFluid(mesh, RHO, MU, dt, forcing=forcing, element=element)
    x = ufl.SpatialCoordinate(mesh)
    fl.u.interpolate(fem.Expression(u_exact(x, fl.t), fl.V.element.interpolation_points))
    fl.p.interpolate(fem.Expression(p_exact(x, fl.t), fl.Q.element.interpolation_points))
    div = 0.0
    for _ in range(steps):
        fl.step()
        div = max(div, fl.divergence())
    return fl, u_exact, p_exact, div


def orders(errors):
    return [math.log2(a / b) for a, b in zip(errors[:-1], errors[1:])]


def test_observed_orders_in_h():
    eu, ep = [], []
    for h in (0.1, 0.05, 0.025):
        fl, u_exact, p_exact, div = simulate(channel(h), 0.01, 5, "space")
        assert fl.mesh.topology.cell_type.name == "triangle"
        assert div < 1e-14
        eu.append(fl.velocity_error(u_exact))
        ep.append(fl.pressure_error(p_exact))
    ou, op = orders(eu), orders(ep)
    assert ou == pytest.approx([2.0, 2.0], abs=0.15), (eu, ou)
    assert op == pytest.approx([1.0, 1.0], abs=0.1), (ep, op)


def test_observed_orders_in_dt():
    mesh = channel(0.05)
    T = 0.2
    runs = [simulate(mesh, T / n, n, "time")[0] for n in (20, 40, 80, 160)]
    du = [r._norm(ufl.inner(r.u - s.u, r.u - s.u)) for r, s in zip(runs[:-1], runs[1:])]
    dp = [r._norm((r.p - s.p) ** 2) for r, s in zip(runs[:-1], runs[1:])]
    assert np.all(np.isfinite(du + dp))
    assert orders(du) == pytest.approx([1.0, 1.0], abs=0.1), (du, orders(du))
    assert orders(dp) == pytest.approx([1.0, 1.0], abs=0.1), (dp, orders(dp))
