r"""The collisional stress of the solids in the FEM backend (thesis 2.21–2.24), as the FV's.

The kinetic-theory part of the solid stress,

    T^c_ij = −p_c δ_ij + μ_c (∂_j u_i + ∂_i u_j),
    p_c = γ f_a(c, e) T,   μ_c = γ d f_b(c, e) √T,   T = (d γ̇)²,

with the closures of :mod:`femgran.closures.kinetic`, mirrors
:meth:`femgran.fv.solver.FVSolver._collisional` on RTCF1 / DQ0:

- μ_c and p_c at the cell centres from the last step's velocities (the FV's cell gradient:
  :class:`~femgran.fem.fluid.CellGradient`), zero in cells with c <= 10⁻⁴ c*; μ_c at the
  vertices by the mean of the cells around them (the FV's corner values);
- the part ∂_j(μ_c ∂_j u_i) implicit, as Patankar conductances added to the solids' upwind
  momentum transport: :func:`~femgran.fem.fluid.fluid_transport` with the solids' mass fluxes
  and no wall term (the solids slip: zero tangential stress at the walls);
- the part ∂_j(μ_c ∂_i u_j) explicit, the lagged transposed stress of the fluid
  (:func:`~femgran.fem.fluid.transposed_stress` of u), and −∇p_c as Bᵀp_c on the facets.

The viscosity machinery is the fluid's (:class:`~femgran.fem.fluid.StaggeredViscosity`).
The solver builds this only when ``physics.collisions`` is on.
"""

from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem

from femgran.closures.kinetic import (
    collisional_number,
    collisional_pressure,
    collisional_shear_rate,
    collisional_viscosity,
    granular_temperature,
)
from femgran.fem.fluid import CellGradient, StaggeredViscosity
from femgran.fv.solver import EMPTY

__all__ = ["CollisionalStress"]


class CollisionalStress:
    """μ_c, p_c and the collisional forms of a :class:`~femgran.fem.solver.FEMSolver`.

    Args:
        solver: the FEM solver (built up to its state Functions and measures).

    Attributes:
        viscosity: μ_c of the cells and vertices (:class:`StaggeredViscosity`, Pa s).
        pressure: p_c of the cells (DQ0, Pa).
    """

    def __init__(self, solver):
        s = solver
        sp = s.scene.species[0]
        self.s = s
        self.diameter, self.restitution = sp.diameter, sp.restitution
        self.rate_kind = s.scene.physics.collisional_rate
        self.viscosity = StaggeredViscosity(s, s.u)
        self.gradient = CellGradient(s, s.u)
        self.pressure = fem.Function(s.Q, name="p_collisional")
        self.f_transpose = fem.form(self.viscosity.transpose(ufl.TestFunction(s.V)))

    def transport(self, u, v):
        """The solids' momentum transport with the collisional conductances (bilinear form)."""
        s = self.s
        return self.viscosity.transport(u, v, s.g_centre, s.g_vertex, wall=0.0)

    def number(self, dt: float) -> float:
        """The largest step number Θ of the explicit p_c at ``dt`` over the cells holding it."""
        s = self.s
        nq = s._nq
        c = s.c.x.array[:nq]
        rate = collisional_shear_rate(self.gradient(), self.rate_kind)[:nq]
        theta = collisional_number(c, rate, self.diameter, self.restitution, dt,
                                   s.vol.x.array[:nq])
        return s._max(np.where(c > EMPTY * s.c_star, theta, 0.0))

    def update(self) -> np.ndarray:
        """μ_c and p_c of the current c and u; returns the explicit force per facet.

        The force is the lagged transposed stress plus Bᵀp_c (local array in the units of
        the predictor's right-hand side, zero on the walls). Call it with the last step's state,
        before the predictor is assembled.
        """
        s = self.s
        c = s.c.x.array
        temp = granular_temperature(collisional_shear_rate(self.gradient(), self.rate_kind),
                                    self.diameter)
        has = c > EMPTY * s.c_star
        mu = np.where(has, collisional_viscosity(c, temp, self.diameter, s.gamma,
                                                 self.restitution), 0.0)
        pc = np.where(has, collisional_pressure(c, temp, s.gamma, self.restitution), 0.0)
        self.viscosity.set(mu)
        self.viscosity.update_shear()
        self.pressure.x.array[:] = pc
        transpose = s._assemble(self.f_transpose)
        return s.inner * (transpose + s._bt(pc[: s._nq]))
