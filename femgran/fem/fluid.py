r"""The ambient fluid of the FEM backend: the two-phase model (thesis 2.25–2.27), laminar or k–ε.

One solid species in a Newtonian fluid that fills the closed box, c0 = 1 − c, mirroring
:mod:`femgran.fv.fluid` step for step on the RTCF1 / DQ0 scheme of :mod:`femgran.fem.solver`:

    ∂(ρ0 u0)/∂t + ∇·(ρ0 u0 u0) = ρ0 g − c0 ∇p0 + ∂_j[μ0 (∂_j u0i + ∂_i u0j)] − K (u0 − u)   (2.26)
    ∂(ρ u)/∂t + ∇·(ρ u u)     = ρ g − ∇p + Coulomb (+ collisional) − c ∇p0 + K (u0 − u)   (2.27)

with ρ0 = c0 γ0, ρ = c γ and K the drag function of the thesis (2.41–2.43,
:func:`femgran.closures.drag.drag_function`). The fluid velocity u0 is a second RTCF1 field
(facet normal fluxes, zero on the walls), the fluid pressure p0 a DQ0 field fixed to zero in the
top-left cell.

Terms in UFL (:func:`fluid_transport`): Patankar's hybrid convection–diffusion of the staggered
control volumes, a_nb = max(F_in, D + F_in/2, 0), written as the upwind transport of
:func:`femgran.fem.terms.momentum_transport` with the conductances D = μ0 A/Δ added — at the
facet-midpoint points of a cell D scales to μ0/2, at the vertex points to μ0/Δ⊥ per unit length
of the half facet, Δ⊥ = (|K⁺| + |K⁻|)/(2|e|); no-slip walls add 2 μ0/Δ⊥ on the tangential
component at the wall's vertices (the half-cell conductance 2 μ0 A/Δ of the FV scheme). The
lagged transposed stress ∂_j(μ ∂_i u0j) is the FV's: cell terms for ∂_i(μ ∂_i u0i) and the
corner values μ ∂v0/∂x, μ ∂u0/∂y paired with the test function's tangential jumps at the facet
end points (:func:`transposed_stress`); for a uniform μ0 it is μ0 ∇(∇·u0).

One step (the FV fluid step, thesis (i)–(xi)):

(i)    K of the last step's slip at the cell centres, the mean of the two cells at a facet;
(ii–iii) both momentum predictors as one coupled system on the facet dofs,
       [[A0 + M0/Δt + κ/Δt, −κ/Δt], [−κ/Δt, A + M/Δt + κ/Δt]] (Û0, Û) = (b0, b), κ = K ΔV Δt/|e|²
       (lumped, dof units), with gravity and the last step's pressures (buoyancy −c∇p0, −∇p)
       on the right, BiCGStab with the exact 2×2 per-facet inverse as preconditioner (a PETSc
       MatNest and a shell PC); the pressure responses are then removed (incremental
       projection);
(iii)  Coulomb friction as bounded link impulses (:mod:`femgran.fem.friction`) with the
       effective masses M + M0 κ/(M0 + κ), the fluid following by κ/(M0 + κ);
(v–vi) the fluid and packing pressures as one bounded VI on a 2-component DQ0 space (SNES
       ``vinewtonrsls``): p0 free with the mixture rows Σ_e [(1 − c̄) U0 + ĉ U]_e = 0 (c̄ the
       mean of the facet's cells, ĉ the transport's donor value), p >= 0 ⊥ the packing rows of
       the dry scheme, the velocities responding through the per-facet
       R = Δt [[M0 + κ, −κ], [−κ, M + κ]]⁻¹;
(viii) donor-cell transport of c with the face values ĉ the pressure problem assumed; a facet
       whose donor flips from iterate to iterate takes min(c⁺, c⁻) for the rest of the step
       (the FV's frozen faces);
(x)    with ``physics.fluid = "k-epsilon"``, k and ε (:mod:`femgran.fem.turbulence`); μ0 + μT
       then replaces μ0 in the fluid's stress, in the cells and (their mean) at the vertices,
       and the lagged transposed stress takes its general form (:func:`transposed_stress`).

``physics.fluid = "buoyancy"`` needs none of this: the fluid is at rest with a hydrostatic
pressure and the solids feel the reduced weight c (γ − γ0) g (the solver's gravity is reduced,
no fluid unknowns are built), as in the FV backend.
"""

from __future__ import annotations

import time

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.checkpoint import Stateful
from femgran.closures.drag import drag_function, slip_speed
from femgran.closures.xp import NP
from femgran.fem import terms
from femgran.fem.facet_transport import FacetTransport, assemble_transport
from femgran.fem.joint import FacetJoint
from femgran.fem.lcp import PIVOTING, BoundedVI, set_options
from femgran.fem.solver import MAX_ITERATIONS, TOL_VELOCITY, SubSolveFailed, _options
from femgran.fv.fluid import FREE_DONOR_ITERATIONS, INITIAL_PRESSURE_STEPS, MIXTURE_TOL
from femgran.fv.solver import EMPTY, PACKED, PACKING_TOL, SolverDiverged, StepInfo

__all__ = ["CellGradient", "FluidPhase", "FractionalStepFluid", "StaggeredViscosity",
           "corner_shear", "fluid_transport", "transposed_stress"]


def fluid_transport(u, v, g_centre, g_vertex, x_centre, vol, ones, mu, mu_vertex, wall: float,
                    n, m):
    r"""Patankar's hybrid convection–diffusion of the staggered control volumes (thesis A.2).

    :func:`femgran.fem.terms.momentum_transport` with a_nb = max(F_in, D + F_in/2, 0) in place
    of the upwind max(F_in, 0): at a cell's facet-midpoint points (interface through the cell
    centre, length L, between facets 2|r| apart) the flux F_in scales by |r|/L, so D = μ L/(2|r|)
    becomes μ/2; at a facet's end points (half facets across which the two control volumes
    meet, their facets Δ⊥ apart) D per unit length is μ/Δ⊥. No-slip walls (``wall`` = 2) add
    2 μ/Δ⊥ on the tangential component at the vertices of the wall facets; free-slip walls
    (``wall`` = 0) nothing.

    Args:
        u: RT trial function.
        v: RT test function.
        g_centre: fluid mass flux density γ0 (1 − c̄) u0 at the cell centres (kg/m²/s).
        g_vertex: its lumped Q1 projection (kg/m²/s).
        x_centre: cell centres (DQ0 vector, m).
        vol: cell areas |K| (DQ0, m²).
        ones: the RT function with all dofs one (|ones·n| = 1/|e| on a facet).
        mu: fluid viscosity μ0 (+ μT) of the cells (DQ0, Pa s).
        mu_vertex: its mean over the cells at every vertex (Q1, Pa s): the FV's corner values.
        wall: conductance factor of the tangential walls (2 no-slip, 0 free-slip).
        n: facet normal.
        m: the measures (:class:`femgran.fem.terms.Measures`).

    Returns:
        The bilinear form (rows of M U/Δt, dof units).
    """
    mesh = u.ufl_function_space().mesh
    x = ufl.SpatialCoordinate(mesh)
    r = x - x_centre
    rr = ufl.dot(r, r)
    f_in = ufl.dot(g_centre, r)
    a_cell = ufl.max_value(ufl.max_value(f_in, 0.5 * mu + 0.5 * f_in), 0.0)
    cell = 4.0 * a_cell * ufl.dot(r, ufl.dot(ufl.grad(u), r)) * ufl.dot(v, r) / rr**2
    t = ufl.as_vector((-n("+")[1], n("+")[0]))
    gn = ufl.dot(g_vertex("+"), n("+"))  # toward side −
    d_int = mu_vertex("+") / (0.5 * (vol("+") + vol("-")) * abs(ufl.dot(ones("+"), n("+"))))
    a_plus = ufl.max_value(ufl.max_value(-gn, d_int - 0.5 * gn), 0.0)
    a_minus = ufl.max_value(ufl.max_value(gn, d_int + 0.5 * gn), 0.0)
    jump_t = ufl.dot(u("+") - u("-"), t)
    facet = a_plus * jump_t * ufl.dot(v("+"), t) - a_minus * jump_t * ufl.dot(v("-"), t)
    form = cell * m.dx_midpoints + facet * m.dS_vertex
    if wall > 0.0:
        te = ufl.as_vector((-n[1], n[0]))
        d_wall = wall * mu_vertex / (vol * abs(ufl.dot(ones, n)))
        form = form + d_wall * ufl.dot(u, te) * ufl.dot(v, te) * m.ds_vertex
    return form


def transposed_stress(u0, v, mu, mu_vertex, shear, n, m):
    r"""The lagged part ∂_j(μ ∂_i u0j) of the fluid's stress (the FV ``_viscous_transpose``).

    Its diagonal part ∂_i(μ ∂_i u0i) is the cell term −∫ μ (∂_x u0x ∂_x vx + ∂_y u0y ∂_y vy) dx
    (on RTCF1 over rectangles ∂_i u0i is constant per cell and ∫_K ∂_i v_i = ±1), its off-diagonal
    part ∂_y(μ ∂_x v0) (rows of u) and ∂_x(μ ∂_y u0) (rows of v) the corner values
    μ_corner ∂v0/∂x and μ_corner ∂u0/∂y (``shear``, a Q1 vector of vertex values) paired, at the
    end points of every facet, with the tangential jump of the test function across it: at a
    vertex that jump picks the facet below (left of) the vertex with + and the one above (right)
    with −, the FV difference of the corner values, and the two half facets through the vertex
    give the control volume's width. For a uniform μ the whole is μ ∇(∇·u0).

    Args:
        u0: the fluid velocity of the last step (RT).
        v: RT test function.
        mu: cell viscosity (DQ0, Pa s).
        mu_vertex: its vertex mean (Q1, Pa s).
        shear: (∂v0/∂x, ∂u0/∂y) at the vertices (Q1 vector, 1/s), :func:`corner_shear`.
        n: facet normal.
        m: the measures.
    """
    cell = -mu * (u0[0].dx(0) * v[0].dx(0) + u0[1].dx(1) * v[1].dx(1)) * m.dx
    jv = v("+") - v("-")
    corner = mu_vertex("+") * (shear("+")[0] * jv[0] * n("+")[1]
                               + shear("+")[1] * jv[1] * n("+")[0])
    return cell + corner * m.dS_vertex


def corner_shear(u0, psi, vol, ones, n, m):
    r"""Lumped Q1 form of the corner shear rates (∂v0/∂x, ∂u0/∂y) (numerator; 1/s).

    At a vertex, ∂v0/∂x is the jump of the vertical component across the vertical facets through
    it over the distance of their cells' centres (right minus left), ∂u0/∂y the jump of the
    horizontal one across the horizontal facets (above minus below); dividing by
    ∫ (|n_x| ψ0 + |n_y| ψ1) dS_vertex averages the facets through the vertex. At wall vertices
    the jumps involve the walls' zero normal velocity, as the FV's wall corners.
    """
    dist = 0.5 * (vol("+") + vol("-")) * abs(ufl.dot(ones("+"), n("+")))
    ju = u0("-") - u0("+")
    return ((ju[1] * n("+")[0] * psi("+")[0] + ju[0] * n("+")[1] * psi("+")[1]) / dist
            * m.dS_vertex)


class StaggeredViscosity:
    """A cell viscosity, its vertex mean and the corner shear rates of a velocity field.

    The FV's μ (cells), μ_corner (mean of the cells at a corner) and the corner ∂v/∂x, ∂u/∂y of
    the lagged transposed stress: what :func:`fluid_transport` and :func:`transposed_stress`
    read. Used for the fluid's μ0 (+ μT) by :class:`FluidPhase` and for the solids' collisional
    viscosity μ_c by :class:`femgran.fem.collisions.CollisionalStress`.

    Args:
        solver: the FEM solver (its spaces, measures and geometry Functions are used).
        velocity: the RT velocity whose lagged transposed stress :meth:`transpose` builds.

    Attributes:
        cell: μ of the cells (DQ0, Pa s); vertex: its mean at the vertices (Q1, Pa s);
        shear: (∂v/∂x, ∂u/∂y) of ``velocity`` at the vertices (Q1 vector, 1/s).
    """

    def __init__(self, solver, velocity):
        s = solver
        self.s, self.velocity = s, velocity
        m = s.m
        self._n = n = ufl.FacetNormal(s.mesh)
        Q1 = fem.functionspace(s.mesh, ("Q", 1))
        psi1 = ufl.TestFunction(Q1)
        self.cell = fem.Function(s.Q)
        self.vertex = fem.Function(Q1)
        self.shear = fem.Function(s._P1)
        self.f_vertex = fem.form(self.cell * psi1 * m.dx_vertex)
        self._lumped = s._assemble(fem.form(psi1 * m.dx_vertex))
        psi = ufl.TestFunction(s._P1)
        self.f_shear = fem.form(corner_shear(velocity, psi, s.vol, s.ones, n, m))
        count = s._assemble(fem.form((abs(n("+")[0]) * psi("+")[0] + abs(n("+")[1]) * psi("+")[1])
                                     * m.dS_vertex))
        self._count = np.where(count > 0, count, np.inf)

    def set(self, mu: np.ndarray) -> None:
        """Set the cell viscosity (local cells, Pa s) and its vertex mean."""
        self.cell.x.array[:] = mu
        self.vertex.x.array[:] = self.s._assemble(self.f_vertex) / self._lumped

    def update_shear(self) -> None:
        """The corner shear rates of the velocity's current state."""
        self.shear.x.array[:] = self.s._assemble(self.f_shear) / self._count

    def transport(self, u, v, g_centre, g_vertex, wall: float):
        """:func:`fluid_transport` with this viscosity (a bilinear form).

        ``g_centre``, ``g_vertex``: the mass fluxes (kg/m²/s); ``wall``: 2 no-slip, 0 slip.
        """
        s = self.s
        return fluid_transport(u, v, g_centre, g_vertex, s.x_centre, s.vol, s.ones, self.cell,
                               self.vertex, wall, self._n, s.m)

    def transpose(self, v):
        """:func:`transposed_stress` of the velocity with this viscosity (a linear form)."""
        return transposed_stress(self.velocity, v, self.cell, self.vertex, self.shear, self._n,
                                 self.s.m)


class CellGradient:
    """∂u_i/∂x_j of an RT velocity at the cell centres, as the FV's (``Grid.cell_gradient``).

    Normal derivatives from the cell's facets (exact on RTCF1), tangential ones central
    differences of the cell-centre velocities (one-sided at walls), written as facet sums
    ½ Σ_e (φ_other − φ_K) n_e/Δ⊥ normalised by the number of facets. Used by the k–ε
    production (:mod:`femgran.fem.turbulence`) and the granular temperature of the collisional
    stress (:mod:`femgran.fem.collisions`).

    Args:
        solver: the FEM solver.
        velocity: the RT velocity (m²/s per facet; the field in m/s).
    """

    def __init__(self, solver, velocity):
        s = solver
        self.s, self.velocity = s, velocity
        n, m = ufl.FacetNormal(s.mesh), s.m
        W = s.g_centre.function_space
        self._normal = fem.Function(W)
        self._e_normal = fem.Expression(ufl.as_vector((velocity[0].dx(0), velocity[1].dx(1))),
                                        W.element.interpolation_points)
        self._uc = fem.Function(W)
        r = ufl.TestFunction(W)
        uc = self._uc
        inv_len = abs(ufl.dot(s.ones("+"), n("+")))
        dist = 0.5 * (s.vol("+") + s.vol("-")) * inv_len
        self.f_tangential = fem.form(
            0.5 * ((uc("-")[0] - uc("+")[0]) * n("+")[1] * (r("+")[0] + r("-")[0])
                   + (uc("-")[1] - uc("+")[1]) * n("+")[0] * (r("+")[1] + r("-")[1]))
            * inv_len / dist * m.dS)
        count = s._assemble(fem.form(
            (abs(n("+")[1]) * (r("+")[0] + r("-")[0]) + abs(n("+")[0]) * (r("+")[1] + r("-")[1]))
            * inv_len * m.dS))
        self._tangential_scale = np.where(count > 0, 2.0 / np.where(count > 0, count, 1.0), 0.0)

    def __call__(self) -> np.ndarray:
        """The gradient of the velocity's current state (local cells, (n, 2, 2), 1/s)."""
        self._normal.interpolate(self._e_normal)
        self._uc.interpolate(self.velocity)
        tang = self.s._assemble(self.f_tangential) * self._tangential_scale
        nrm, tang = self._normal.x.array.reshape(-1, 2), tang.reshape(-1, 2)
        grad = np.zeros((nrm.shape[0], 2, 2))
        grad[:, 0, 0], grad[:, 1, 1] = nrm[:, 0], nrm[:, 1]
        grad[:, 0, 1], grad[:, 1, 0] = tang[:, 0], tang[:, 1]
        return grad


class _PairInverse:
    """Shell preconditioner: the exact inverse of the 2×2 diagonal block of every facet."""

    def __init__(self):
        self.d0 = self.d1 = self.k = None

    def set(self, d0, d1, k) -> None:
        self.d0, self.d1, self.k = d0, d1, k
        self.det = d0 * d1 - k * k

    def apply(self, _pc, x, y):
        x0, x1 = (s.getArray(readonly=True) for s in x.getNestSubVecs())
        y0, y1 = y.getNestSubVecs()
        y0.setArray((self.d1 * x0 + self.k * x1) / self.det)
        y1.setArray((self.k * x0 + self.d0 * x1) / self.det)


class FluidPhase(Stateful):
    """State and sub-steps of the ambient fluid on the FEM scheme (thesis 2.26).

    The owning :class:`~femgran.fem.solver.FEMSolver` delegates its step to :meth:`step`.

    Args:
        solver: the FEM solver (its spaces, forms and solid state are used).

    Attributes:
        u0: fluid velocity (RT normal fluxes, m²/s); p0: fluid pressure (Pa, DQ0), zero in the
            top-left cell.
        mixture_residual: after each step, the largest |Σ_e [(1 − c̄) U0 + ĉ U]_e| Δt/|K|
            (fraction of a cell's volume the mixture gained or lost).
    """

    #: what a checkpoint holds (femgran.checkpoint), with the solver counters of describe()
    STATE = (
        "u0",
        "p0",
        "mixture_residual",
        "_initialised",
        "pivoting_solves",
        "semismooth_solves",
        "turbulence",
    )

    def __init__(self, solver):
        s = solver
        self.diameter = s.scene.species[0].diameter
        self._build_fluid(s)
        msh, V = s.mesh, s.V
        m, n = s.m, ufl.FacetNormal(msh)
        # the joint pressure problem on (p0, p): 2-component DQ0
        Q2 = fem.functionspace(msh, ("DQ", 0, (2,)))
        self.Q2 = Q2
        P, T = ufl.TrialFunction(Q2), ufl.TestFunction(Q2)
        # mix0, mix1, a1, b1 per facet: the forms' coefficients (the solver assembles from
        # arrays, femgran.fem.joint; the forms are the definition and the test)
        self.coef = [fem.Function(V) for _ in range(4)]
        self.w_mix = fem.Function(V)  # (1 − c̄) Û0 + ĉ Û per facet
        wp, wm = terms.side_weights(s.c, s.u_k, n, s.c_star, PACKED, s._inflow_empty)
        sc = s.scale
        rows_mix = sc("+") * T[0]("+") - sc("-") * T[0]("-")
        rows_pack = wp * sc("+") * T[1]("+") - wm * sc("-") * T[1]("-")
        j0, j1 = P[0]("+") - P[0]("-"), P[1]("+") - P[1]("-")

        def k(f):
            return abs(ufl.dot(f("+"), n("+")))

        c0, c1, c2, c3 = self.coef
        self.f_joint = fem.form(((k(c0) * j0 + k(c1) * j1) * rows_mix
                                 + (k(c2) * j0 + k(c3) * j1) * rows_pack) * m.dS)
        room = (s.c_star - s.c) / (s.c_star * s._dt_c)
        self.f_joint_rhs = fem.form(
            sc * room * T[1] * m.dx
            + ufl.dot(self.w_mix("+"), n("+")) * rows_mix * m.dS
            + ufl.dot(s.u_hat("+"), n("+")) * rows_pack * m.dS)
        # the same operator and right-hand side assembled from the facet arrays (the forms
        # above define them and are the check, tests/fem/test_joint.py)
        self.joint = FacetJoint(s, Q2)
        self._build_solvers()
        self._build_geometry()
        # hydrostatic start, ∇p0 = γ0 g, zero in the reference cell
        xc = s.x_centre.x.array.reshape(-1, 2)
        ref_x = self._ref_centre
        self.p0.x.array[:] = self.gamma0 * (s.gx * (xc[:, 0] - ref_x[0])
                                            + s.gy * (xc[:, 1] - ref_x[1]))

    # ------------------------------------------------------------------------------------------
    def _build_fluid(self, s) -> None:
        """The fluid's own state and forms: u0, p0, its transport, viscosity and k–ε."""
        scene = s.scene
        self.s = s
        self.gamma0 = scene.fluid.density
        self.mu0 = scene.fluid.viscosity
        self.no_slip = scene.boundary.fluid_wall == "no-slip"
        V, Q = s.V, s.Q
        self.u0 = fem.Function(V, name="u0_flux")
        self.p0 = fem.Function(Q, name="p_fluid")
        self._w = fem.Function(V)  # work
        self.g0 = fem.Function(V)
        W = s.g_centre.function_space
        self.g0_centre = fem.Function(W)
        self.g0_vertex = fem.Function(s._P1)
        self._ucell = fem.Function(W)
        self._u0cell = fem.Function(W)
        self.mixture_residual = 0.0
        self.pivoting_solves = 0  # joint pressure solves that needed the pivoting LU
        self._joint_key = None  # (face values, donor signs) of the assembled joint matrix
        self._initialised = False
        m = s.m
        v, uu = ufl.TestFunction(V), ufl.TrialFunction(V)
        wall = 2.0 if self.no_slip else 0.0
        # viscosity μ0 (+ μT) of the cells, its vertex mean (the FV's corner values) and the
        # corner shear of u0 (the lagged transposed stress)
        self.viscous = StaggeredViscosity(s, self.u0)
        self.f_momentum0 = fem.form(self.viscous.transport(uu, v, self.g0_centre,
                                                           self.g0_vertex, wall))
        # the same from facet arrays when the solver assembles its transport so (quadrilaterals)
        self.transport0 = None
        if s.transport is not None:
            self.transport0 = FacetTransport(s, self.g0_centre, self.g0_vertex, self.viscous,
                                             wall)
        self.f_g0_vertex = fem.form(ufl.inner(self.g0, ufl.TestFunction(s._P1)) * m.dx_vertex)
        self.f_transpose = fem.form(self.viscous.transpose(v))
        self.turbulence = None  # k–ε (physics.fluid = "k-epsilon"), femgran.fem.turbulence
        if scene.physics.fluid == "k-epsilon":
            from femgran.fem.turbulence import KEpsilon

            self.turbulence = KEpsilon(self)
        self._set_viscosity(s.c.x.array)

    def _build_solvers(self) -> None:
        s = self.s
        self.A0 = dolfinx.fem.petsc.create_matrix(self.f_momentum0)
        if self.transport0 is not None:
            self.transport0.attach(self.A0)
        self._kd = []
        for _ in range(2):
            K = PETSc.Mat().createAIJ(s.A.getSizes(), nnz=(1, 0), comm=s.comm)
            K.setUp()
            K.setDiagonal(s._diag)
            K.assemble()
            self._kd.append(K)
        self.N = PETSc.Mat().createNest([[self.A0, self._kd[0]], [self._kd[1], s.A]],
                                        comm=s.comm)
        self._rhs = PETSc.Vec().createNest([self.A0.createVecLeft(), s.A.createVecLeft()],
                                           comm=s.comm)
        self._sol = PETSc.Vec().createNest([self.A0.createVecRight(), s.A.createVecRight()],
                                           comm=s.comm)
        self._pair = _PairInverse()
        self._coupled_solvers(self._pair)
        self._bt_vec = s.B.createVecRight()

    def _build_geometry(self) -> None:
        s = self.s
        xc = s.x_centre.x.array.reshape(-1, 2)
        c_from, c_to = s._sides_cells
        a, b = xc[c_from], xc[c_to]
        low = (a[:, 0] + a[:, 1]) <= (b[:, 0] + b[:, 1])  # the FV's low-index cell is 'from'
        sign = self._local(np.where(low, 1.0, -1.0))
        self._from_low = sign > 0
        # the reference cell of p0: top-left (the FV's cell (0, ny − 1))
        own = xc[: s._nq]
        key = own[:, 0] - own[:, 1] if own.size else np.array([np.inf])
        kk = int(np.argmin(key))
        best = s.comm.allreduce((float(key[kk]), s.comm.rank), op=MPI.MINLOC)
        self._ref = kk if s.comm.rank == best[1] else None
        centre = own[kk] if s.comm.rank == best[1] else np.zeros(2)
        self._ref_centre = s.comm.allreduce(centre, op=MPI.SUM)

    # ------------------------------------------------------------------------------------------
    # helpers on local (owned + ghost) arrays of the RT space
    def _local(self, owned: np.ndarray) -> np.ndarray:
        w = self._w.x
        w.array[: self.s._nv] = owned[: self.s._nv]
        w.scatter_forward()
        return w.array.copy()

    def _cells_to_facets(self, cell_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values of the cells on the 'from' and 'to' sides of every facet (local arrays)."""
        return tuple(self._local(cell_values[cells]) for cells in self.s._sides_cells)

    def _bt(self, p_owned: np.ndarray) -> np.ndarray:
        """Bᵀp per facet (p⁺ − p⁻ in the dof direction, Pa), local array."""
        s = self.s
        s._p_work.x.array[: s._nq] = p_owned
        s._p_work.x.scatter_forward()
        s.B.multTranspose(s._p_work.x.petsc_vec, self._bt_vec)
        return self._local(self._bt_vec.getArray(readonly=True))

    def _lo_hi(self, sides):
        c_from, c_to = sides
        return (np.where(self._from_low, c_from, c_to), np.where(self._from_low, c_to, c_from))

    def _donor(self, sides, U, frozen):
        """The transport's face values ĉ: donor by the FV convention (U = 0: the low cell)."""
        lo, hi = self._lo_hi(sides)
        forward = np.where(self._from_low, U, -U) >= 0.0
        return np.where(frozen, np.minimum(lo, hi), np.where(forward, lo, hi))

    def _outflow(self, flux_local: np.ndarray) -> np.ndarray:
        """Σ_e outflow of every owned cell for facet fluxes (m²/s)."""
        s = self.s
        self._w.x.array[:] = flux_local
        out = s.B.createVecLeft()
        s.B.mult(self._w.x.petsc_vec, out)
        arr = out.getArray(readonly=True).copy()
        out.destroy()
        return arr

    def _coupled_solvers(self, context) -> None:
        """The coupled predictor's KSP and the joint pressure VI (also the species fluid's).

        The KSP solves ``self.N``, preconditioned by the Python PC ``context`` (the exact
        per-facet inverse); the VI's operator is ``f_joint``.
        """
        s = self.s
        prefix, opts = _options(s.scene, "fluid_predictor")
        ksp = PETSc.KSP().create(s.comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(self.N)
        pc = ksp.getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonContext(context)
        set_options(prefix, opts, ksp.setFromOptions)
        self.ksp = ksp
        self.J = self.joint.mat  # FacetJoint: f_joint assembled from the facet arrays
        prefix, opts = _options(s.scene, "fluid_pressure")
        self.vi = BoundedVI(self.J, prefix, opts, tol=PACKING_TOL, cached=True)
        self._vi_options = (prefix, opts)
        self._vi_pivoting = None  # MUMPS, built when PETSc's LU meets a zero pivot

    # ------------------------------------------------------------------------------------------
    # state for the backend interface
    def _save(self):
        """A copy of the fluid state."""
        turb = self.turbulence._save() if self.turbulence is not None else None
        return self.u0.x.array.copy(), self.p0.x.array.copy(), self.mixture_residual, turb

    def _restore(self, state) -> None:
        """Go back to a state from :meth:`_save`."""
        self.u0.x.array[:], self.p0.x.array[:], self.mixture_residual, turb = state
        if turb is not None:
            self.turbulence._restore(turb)

    def dofs(self) -> int:
        """Fluid unknowns: the RT fluxes and the DQ0 pressure (and k, ε)."""
        s = self.s
        extra = self.turbulence.dofs() if self.turbulence is not None else 0
        return s.V.dofmap.index_map.size_global + s.Q.dofmap.index_map.size_global + extra

    def kinetic_energy(self) -> float:
        """½ Σ_e γ0 (1 − c̄) ΔV_e u0_e² per metre of depth (J/m)."""
        s = self.s
        nv = s._nv
        cbar = 0.5 * (s._c_sides[0] + s._c_sides[1])[:nv]
        U = self.u0.x.array[:nv]
        return 0.5 * self.gamma0 * s._sum((1.0 - cbar) * s.mass_geometric[:nv] * U**2)

    # ------------------------------------------------------------------------------------------
    def step(self) -> StepInfo:
        """One step of both phases (see the module docstring)."""
        if not self._initialised:
            self._initialise_pressures()
        return self._step()

    def _initialise_pressures(self) -> None:
        """Pressures consistent with the initial state, by steps whose motion is discarded.

        As :meth:`femgran.fv.fluid.FluidPhase._initialise_pressures`: the predictors carry the
        last step's pressures, so the first real step must start from the static balance.
        """
        s = self.s
        for _ in range(INITIAL_PRESSURE_STEPS):
            state = (s.c.x.array.copy(), s.u.x.array.copy(), s._c_sides, s._lam, s.t, s.n)
            fluid = self._save()
            self._step(check=False)
            p, p0 = s.p.x.array.copy(), self.p0.x.array.copy()
            s.c.x.array[:], s.u.x.array[:] = state[0], state[1]
            s._c_sides, s._lam, s.t, s.n = state[2:]
            self._restore(fluid)
            s.p.x.array[:], self.p0.x.array[:] = p, p0
        self._initialised = True

    def _step(self, check: bool = True) -> StepInfo:
        s = self.s
        info = StepInfo()
        tim = info.timings
        t0 = time.perf_counter()
        self._joint_key = None  # the joint pressure matrix is assembled anew in every step
        nv, nq, dt = s._nv, s._nq, s.dt
        inner = s.inner
        sides = s._c_sides
        cbar = 0.5 * (sides[0] + sides[1])
        mass = s._face_mass(sides)
        m0 = np.where(inner > 0, self.gamma0 * (1.0 - cbar) * s.mass_geometric, 1.0)
        kappa = self._drag(sides) * s.mass_geometric * dt
        live = (cbar > EMPTY * s.c_star) & (inner > 0)
        kappa = np.where(live, kappa, 0.0)
        # the per-facet response R = Δt [[M0 + κ, −κ], [−κ, M + κ]]⁻¹ to the forces
        # (F0, F) = ((1 − c̄) Bᵀp0, c̄ Bᵀp0 + Bᵀp)
        det = m0 * mass + kappa * (m0 + mass)
        r00 = np.where(live, dt * (mass + kappa) / det, dt / (m0 + kappa)) * inner
        r01 = np.where(live, dt * kappa / det, 0.0) * inner
        r11 = np.where(live, dt * (m0 + kappa) / det, 0.0) * inner
        o = 1.0 - cbar
        a0, b0 = r00 * o + r01 * cbar, r01
        a1, b1 = r01 * o + r11 * cbar, r11
        follow = np.where(live, kappa / (m0 + kappa), 0.0)
        m_eff = det / (m0 + kappa)
        U_old = s.u.x.array.copy()
        W_old = self.u0.x.array.copy()
        c_old = s.c.x.array.copy()
        if self.turbulence is not None:
            self._set_viscosity(c_old)
        # (ii–iii) the coupled predictors
        s._mass_fluxes(sides, mass)
        self.g0.x.array[:] = self.gamma0 * o * W_old * inner
        self.g0_centre.interpolate(self.g0)
        self.g0_vertex.x.array[:] = s._assemble(self.f_g0_vertex) / s._lumped_p1
        bt0 = self._bt(self.p0.x.array[:nq])
        bt1 = self._bt(s.p.x.array[:nq])
        coll = s.collisions.update() if s.collisions is not None else None
        self._predict(mass, m0, kappa, live, U_old, W_old, cbar, bt0, bt1, coll)
        Uh = self._U - a1 * bt0 - b1 * bt1  # pressure-free
        Wh = self._W - a0 * bt0 - b0 * bt1
        uk, wk = U_old.copy(), W_old.copy()
        pk, p0k = s.p.x.array[:nq].copy(), self.p0.x.array[:nq].copy()
        frozen = np.zeros(uk.shape, bool)
        friction = s.friction
        if friction is not None:
            half_weight = 0.5 * s.gamma * s.c.x.array[:nq] * (-s.weight_gy) * s._dy
            p_load = s._friction_pressure(pk)
            friction.set_masses((inner / m_eff)[:nv])
        lam = s._lam
        tim["predictor"] = time.perf_counter() - t0
        tim["friction"] = tim["pressure"] = 0.0
        bt0k, bt1k = bt0, bt1  # Bᵀ of the iterate's pressures
        for k in range(1, MAX_ITERATIONS + 1):
            t1 = time.perf_counter()
            us, ws = Uh, Wh
            if friction is not None:  # (iii) Coulomb shear for the current pressures
                gp = a1 * bt0k + b1 * bt1k
                s._u_fric.x.array[:] = Uh + gp
                lam, res = friction.project(s._u_fric.x.petsc_vec,
                                            friction.link_load(p_load, half_weight), dt, lam)
                if not res.converged:
                    raise SubSolveFailed(
                        f"friction projection not converged: natural residual {res.error:.2e}"
                        f" m/s after {res.iterations} SNES VI iterations (reason {res.reason})",
                        s.t, s.n, "friction")
                s._u_fric.x.scatter_forward()
                us = np.where(live, s._u_fric.x.array, 0.0) - gp
                ws = Wh + follow * (us - Uh)
                info.friction_iterations += res.iterations
            t2 = time.perf_counter()
            tim["friction"] += t2 - t1
            # (v–vi) fluid and packing pressures together, donor cells of the last iterate
            s.u_k.x.array[:] = uk
            faces_k = self._donor(sides, uk, frozen)
            p0n, pn, its = self._pressures(us, ws, faces_k, o, (a0, b0, a1, b1), p0k, pk)
            info.lcp_iterations += its
            bt0k, bt1k = self._bt(p0n), self._bt(pn)
            un = us + a1 * bt0k + b1 * bt1k
            wn = ws + a0 * bt0k + b0 * bt1k
            tim["pressure"] += time.perf_counter() - t2
            lo, hi = self._lo_hi(sides)
            donor = np.where(np.where(self._from_low, un, -un) >= 0.0, lo, hi)
            moving = (donor > EMPTY * s.c_star)[:nv]
            dun = (np.abs(un - uk) / s.length)[:nv]
            dwn = (np.abs(wn - wk) / s.length)[:nv]
            change = max(s._max(dun[moving]), s._max(dwn))
            faces_n = self._donor(sides, un, frozen)
            du = (faces_n - faces_k) * un
            flipped = s._max(np.abs(self._outflow(du)) * dt / s.vol.x.array[:nq])
            if flipped > MIXTURE_TOL and k >= FREE_DONOR_ITERATIONS:
                frozen |= np.abs(du) > 0.0
                info.frozen_faces = int(s._sum(frozen[:nv].astype(float)))
            uk, wk, pk, p0k = un, wn, pn, p0n
            if friction is not None:
                p_load = s._friction_pressure(pk)
            info.iterations, info.velocity_change = k, change
            if change < TOL_VELOCITY and k > 1 and flipped <= MIXTURE_TOL:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport with the face values the pressure problem assumed
        t3 = time.perf_counter()
        old = (s.c.x.array.copy(), s.u.x.array.copy(), s.p.x.array.copy(), sides, s._lam,
               self._save())
        uk = np.where(cbar > EMPTY * s.c_star, uk, 0.0)
        if check:  # Courant halving (FEMSolver.step); not in the discarded initial steps
            s._courant(uk, old[0])
        faces = self._donor(sides, uk, frozen)
        outflow = self._outflow(faces * uk)
        s.c.x.array[:nq] = s.c.x.array[:nq] - dt * outflow / s.vol.x.array[:nq]
        s.c.x.scatter_forward()
        self.mixture_residual = s._max(np.abs(self._outflow(o * wk + faces * uk))
                                       * dt / s.vol.x.array[:nq])
        s.u.x.array[:] = uk
        s.p.x.array[:nq] = pk
        s.p.x.scatter_forward()
        self.u0.x.array[:] = wk
        self.p0.x.array[:nq] = p0k
        self.p0.x.scatter_forward()
        s._c_sides = s._facet_fractions()
        s._hold_unfed()  # the donor inflow rule's facets that carry nothing (after the residual)
        tim["transport"] = time.perf_counter() - t3
        s.t += dt
        s.n += 1
        if check:
            try:
                s._check()
                self._check()
                if self.turbulence is not None:  # (x) k–ε with the new velocities
                    t4 = time.perf_counter()
                    self.turbulence.step(c_old, sides)
                    tim["turbulence"] = time.perf_counter() - t4
            except SolverDiverged:
                s.c.x.array[:], s.u.x.array[:], s.p.x.array[:], s._c_sides = old[:4]
                s._lam = old[4]
                self._restore(old[5])
                raise
        s._lam = lam
        tim["checks"] = time.perf_counter() - t3 - tim["transport"] - tim.get("turbulence", 0.0)
        return info

    # -- sub-steps --------------------------------------------------------------------------------
    def _set_viscosity(self, c) -> None:
        """μ0 (+ μT of the k–ε state for the fractions ``c``) in the cells and at the vertices."""
        mu = np.full(self.viscous.cell.x.array.shape, self.mu0)
        if self.turbulence is not None:
            mu = mu + self.turbulence.eddy_viscosity(c)
        self.viscous.set(mu)

    def _drag(self, sides) -> np.ndarray:
        """K (2.41–2.43) at the cell centres from the last step's slip; the mean at facets."""
        s = self.s
        self._ucell.interpolate(s.u)
        self._u0cell.interpolate(self.u0)
        uc = self._ucell.x.array.reshape(-1, 2)
        wc = self._u0cell.x.array.reshape(-1, 2)
        c = s.c.x.array
        k_cell = drag_function(c, 1.0 - c, slip_speed(wc, uc), self.diameter, self.gamma0,
                               self.mu0)
        k_from, k_to = self._cells_to_facets(k_cell)
        return 0.5 * (k_from + k_to)

    def _predict(self, mass, m0, kappa, live, U_old, W_old, cbar, bt0, bt1,
                 collisional=None) -> None:
        """(ii–iii) the coupled predictors; sets ``_U``, ``_W`` (local, solid zero if not live).

        ``collisional``: the solids' explicit collisional force (local array), or None; the
        solids' transport form then holds the collisional conductances.
        """
        s = self.s
        nv, dt, inner = s._nv, s.dt, s.inner
        A, A0 = s.A, self.A0
        assemble_transport(A, s.transport, s.f_momentum, s.bc)
        assemble_transport(A0, self.transport0, self.f_momentum0, s.bc)
        k_dt = (inner * kappa / dt)[:nv]
        s._diag.setArray((inner * mass / dt)[:nv] + k_dt)
        A.setDiagonal(s._diag, addv=PETSc.InsertMode.ADD_VALUES)
        s._diag.setArray((inner * m0 / dt)[:nv] + k_dt)
        A0.setDiagonal(s._diag, addv=PETSc.InsertMode.ADD_VALUES)
        s._diag.setArray(-k_dt)
        for K in self._kd:
            K.setDiagonal(s._diag)
        self.N.assemble()
        d0 = A0.getDiagonal().getArray(readonly=True).copy()
        d1 = A.getDiagonal().getArray(readonly=True).copy()
        self._pair.set(d0, d1, k_dt)
        self.viscous.update_shear()
        transpose = s._assemble(self.f_transpose)
        b1 = inner * (mass * (U_old / dt + s.gravity_flux) + cbar * bt0 + bt1)
        if collisional is not None:  # the solids' explicit collisional force
            b1 = b1 + collisional
        b0 = inner * (m0 * (W_old / dt + s.gravity_flux) + transpose + (1.0 - cbar) * bt0)
        r0, r1 = self._rhs.getNestSubVecs()
        r0.setArray(b0[:nv])
        r1.setArray(b1[:nv])
        x0, x1 = self._sol.getNestSubVecs()
        x0.setArray(W_old[:nv])
        x1.setArray(U_old[:nv])
        self.ksp.setInitialGuessNonzero(True)
        self.ksp.solve(self._rhs, self._sol)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise SolverDiverged(f"coupled momentum predictor: KSP diverged (reason {reason})",
                                 s.t, s.n, "u0")
        x0, x1 = self._sol.getNestSubVecs()
        self._W = self._local(x0.getArray(readonly=True)) * inner
        self._U = np.where(live, self._local(x1.getArray(readonly=True)), 0.0)

    def _pressures(self, us, ws, faces, o, resp, p0k, pk):
        """(v–vi) the fluid and packing pressures as one bounded VI; returns p0, p, iterations."""
        s = self.s
        a0, b0, a1, b1 = resp
        nq = s._nq
        self.w_mix.x.array[:] = o * ws + faces * us
        s.u_hat.x.array[:] = us
        J = self.J
        # J depends on the step's responses (fixed in a step), the face values and the donor
        # sides of u_k (side weights): while neither changes, J is the one of the last iteration
        key = (faces.copy(), np.sign(s.u_k.x.array))
        same = self._joint_key is not None and all(
            np.array_equal(a, b) for a, b in zip(key, self._joint_key))
        rows = self._joint_rows()
        if not s.comm.allreduce(same, op=MPI.LAND):
            joint = self.joint
            K = [joint.facet_values(arr) for arr in
                 (o * a0 + faces * a1, o * b0 + faces * b1, a1, b1)]
            joint.assemble_matrix(np.array(K).reshape(2, 2, -1), *rows)
            self._joint_key = key
        self.vi.q.setArray(self._joint_rhs(rows))
        diag = J.getDiagonal().getArray(readonly=True)[1::2]
        dmax = s._max(diag)
        candidates = diag > 1e-12 * dmax
        lower = np.empty(2 * nq)
        upper = np.empty(2 * nq)
        lower[0::2], upper[0::2] = -PETSc.INFINITY, PETSc.INFINITY
        lower[1::2] = 0.0
        upper[1::2] = np.where(candidates, PETSc.INFINITY, 0.0)
        x = np.empty(2 * nq)
        x[0::2], x[1::2] = p0k, np.where(candidates, pk, 0.0)
        if self._ref is not None:
            lower[2 * self._ref] = upper[2 * self._ref] = 0.0
        res = self._solve_vi(x, lower, upper)
        if not res.converged:
            raise SubSolveFailed(
                f"fluid and packing pressures not converged: error {res.error:.2e} after"
                f" {res.iterations} SNES VI iterations (reason {res.reason})", s.t, s.n, "p0")
        return x[0::2].copy(), x[1::2].copy(), res.iterations

    def _joint_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Row factors ω s of the joint problem's (mixture, packing) rows in the + and − cells.

        The donor weights of ``f_joint``, with the FV's convention where u_k is zero (the low
        cell is the donor, as in :meth:`_donor`): the form's own test of u_k·n = 0 is decided by
        the round-off of the neighbouring basis functions at the facet (1e-30, either sign).
        """
        s, joint = self.s, self.joint
        sc_p, sc_m = joint.cell_values(s.scale.x.array)
        c_p, c_m = joint.cell_values(s.c.x.array)
        cp, cm = c_p / s.c_star, c_m / s.c_star
        wp, wm = terms.donor_weights(self._joint_direction(s.u_k), cp, cm,
                                     np.where(cp >= PACKED, 1.0, 0.0),
                                     np.where(cm >= PACKED, 1.0, 0.0), NP, s._inflow_empty)
        return np.array([sc_p, wp * sc_p]), np.array([sc_m, wm * sc_m])

    def _joint_direction(self, u_dir) -> np.ndarray:
        """The facet values of ``u_dir`` for the donor weights, ±1 where zero (low cell donor)."""
        un = self.joint.facet_values(u_dir.x.array)
        return np.where(un == 0.0, np.where(self.joint.facet_values(self._from_low), 1.0, -1.0),
                        un)

    def _joint_rhs(self, rows) -> np.ndarray:
        """The joint problem's right-hand side (``f_joint_rhs``) on the owned cells."""
        s, joint, nq = self.s, self.joint, self.s._nq
        flux = np.array([joint.facet_values(self.w_mix.x.array),
                         joint.facet_values(s.u_hat.x.array)])
        c = s.c.x.array[:nq]
        room = (s.c_star - c) / (s.c_star * s.dt)
        cell = np.array([np.zeros(nq), s.scale.x.array[:nq] * room * s.vol.x.array[:nq]])
        return joint.assemble_vector(flux, *rows, cell)

    def _solve_vi(self, x, lower, upper):
        """The joint pressure VI (``vi``, its ``q`` set) from ``x`` (in place), MUMPS fallback."""
        guess = x.copy()
        res = self.vi.solve(x, lower, upper)
        if not res.converged and res.reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE:
            # the reduced systems are not symmetric; PETSc's own LU does not pivot and met a
            # zero pivot near rest (set 4, a = 2, 2 cm cells, t = 1.52 s): MUMPS pivots, but
            # costs twice as much per solve, so it is the fallback (collective: SNES's reason)
            if self._vi_pivoting is None:
                prefix, opts = self._vi_options
                self._vi_pivoting = BoundedVI(
                    self.J, prefix + "pivoting_",
                    {**opts, **PIVOTING}, tol=PACKING_TOL, cached=True)
            x[:] = guess
            self.vi.q.copy(self._vi_pivoting.q)
            res = self._vi_pivoting.solve(x, lower, upper)
            self.pivoting_solves += 1
        return res

    def _check(self) -> None:
        s = self.s
        for name, arr in (("u0", self.u0.x.array[: s._nv]), ("p0", self.p0.x.array[: s._nq])):
            bad = s.comm.allreduce(int(np.count_nonzero(~np.isfinite(arr))), op=MPI.SUM)
            if bad:
                raise SolverDiverged(f"{bad} non-finite values", s.t, s.n, name)



#: Velocity elements of :class:`FractionalStepFluid` (on triangles, on quadrilaterals); the
#: pressure is DG0 (DQ0). Both are H(div)-conforming with ∇·V = DG0, so the projected velocity
#: is divergence-free pointwise; BDM1 holds every linear field, which the interior-penalty
#: viscous form needs to be consistent, lowest-order RT does not (its gradient in a triangle is
#: a multiple of the identity): measured below (tests/mms), RT1 loses the velocity's order.
ELEMENTS = {"bdm": ("BDM", "BDMCF"), "rt": ("RT", "RTCF")}


class FractionalStepFluid:
    r"""The fluid alone: an incremental pressure-correction scheme on any 2D mesh.

    The fluid momentum and continuity of the two-phase model without solids (c0 = 1, thesis
    2.26 with K = 0), in a closed box with no-slip walls,

        ρ (∂u/∂t + (u·∇)u) = −∇p + μ Δu + f,   ∇·u = 0,   u = 0 on ∂Ω,

    on lowest-order Raviart–Thomas velocities (RT1 on triangles, RTCF1 on quadrilaterals; the
    normal component is continuous, so u·n = 0 is essential) and DG0 pressures (DQ0 on
    quadrilaterals). One step Δt (Goda's incremental scheme with backward Euler):

    1. **predictor** ũ: ρ(ũ − uⁿ)/Δt + c(uⁿ; ũ) + a(ũ) − ∇pⁿ = f^{n+1}, with the convection
       linearised about uⁿ in the upwind DG form for H(div) velocities,
       c(w; u, v) = −∫ ρ u·(w·∇)v dx + Σ_F ∫_F ρ (w·n) u_up·[v] ds (exact for ∇·w = 0, which
       the projected uⁿ satisfies pointwise), and the viscous term in the symmetric interior
       penalty form (tangential jumps: the normal ones vanish),
       a(u, v) = ∫ μ ∇u:∇v − ∫_F μ ({∇u}:[v⊗n] + {∇v}:[u⊗n]) + ∫_F μ σ/h_F [u⊗n]:[v⊗n],
       over interior and wall facets (u = 0 there by Nitsche), σ = :data:`PENALTY`;
    2. **projection**: the mixed RT × DG0 problem ρ(u − ũ)/Δt − ∇φ = 0, ∇·u = 0, i.e. the L²
       projection of ũ onto discretely (here: pointwise) divergence-free RT fields;
    3. **update** pⁿ⁺¹ = pⁿ + φ.

    Forms are compiled once; the time and the data enter through :class:`dolfinx.fem.Constant`
    and :class:`dolfinx.fem.Function` objects. Both solves are direct (MUMPS), each with its
    own PETSc options prefix. The pressure is fixed by its value in one cell (the continuity
    row dropped there is implied by the others in a closed box); :meth:`pressure_error`
    compares mean-free fields.

    Args:
        mesh: a DOLFINx mesh of triangles or quadrilaterals.
        density: ρ (kg/m³).
        viscosity: μ (Pa s).
        dt: Δt (s).
        forcing: ``forcing(x, t)`` → UFL vector f (N/m³) of the spatial coordinate and the time
            Constant (s); None for no forcing.
        convection: whether the (u·∇)u term is solved.
        prefix: PETSc options prefix; the sub-steps append ``predictor_`` and
            ``projection_``.

    Attributes:
        u: velocity (m/s); p: pressure (Pa); t: time Constant (s).
    """

    #: Interior penalty σ of the viscous form (σ/h_F; 10 is ample for degree 1).
    PENALTY = 10.0

    def __init__(self, mesh, density: float, viscosity: float, dt: float, forcing=None,
                 convection: bool = True, element: str = "bdm",
                 prefix: str = "femgran_fluid_alone_"):
        import basix.ufl
        import dolfinx.fem.petsc as fpetsc

        self.mesh = mesh
        simplex = mesh.topology.cell_type in (dolfinx.mesh.CellType.triangle,)
        if element not in ELEMENTS:
            raise ValueError(f"element: expected one of {', '.join(ELEMENTS)}, got {element!r}")
        rt = ELEMENTS[element][0 if simplex else 1]
        dg = "DG" if simplex else "DQ"
        cell = mesh.basix_cell()
        e_u = basix.ufl.element(rt, cell, 1)
        e_p = basix.ufl.element(dg, cell, 0)
        self.V = fem.functionspace(mesh, e_u)
        self.Q = fem.functionspace(mesh, e_p)
        self.Z = fem.functionspace(mesh, basix.ufl.mixed_element([e_u, e_p]))
        self.u = fem.Function(self.V, name="u")
        self.u_tilde = fem.Function(self.V)
        self.p = fem.Function(self.Q, name="p")
        self.z = fem.Function(self.Z)
        self.t = fem.Constant(mesh, 0.0)
        self.dt = dt
        rho, mu = density, viscosity
        k = fem.Constant(mesh, 1.0 / dt)
        x = ufl.SpatialCoordinate(mesh)
        n = ufl.FacetNormal(mesh)
        h = ufl.CellDiameter(mesh)
        u, v = ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        w = self.u  # the advecting velocity uⁿ

        def jump_n(a):
            return ufl.outer(a("+"), n("+")) + ufl.outer(a("-"), n("-"))

        sigma = self.PENALTY
        a = (rho * k * ufl.inner(u, v) * ufl.dx
             + mu * ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
             - mu * ufl.inner(ufl.avg(ufl.grad(u)), jump_n(v)) * ufl.dS
             - mu * ufl.inner(ufl.avg(ufl.grad(v)), jump_n(u)) * ufl.dS
             + mu * sigma / ufl.avg(h) * ufl.inner(jump_n(u), jump_n(v)) * ufl.dS
             - mu * ufl.inner(ufl.grad(u), ufl.outer(v, n)) * ufl.ds
             - mu * ufl.inner(ufl.grad(v), ufl.outer(u, n)) * ufl.ds
             + mu * sigma / h * ufl.inner(u, v) * ufl.ds)
        if convection:
            wn = ufl.dot(w("+"), n("+"))
            u_up = ufl.conditional(ufl.gt(wn, 0.0), u("+"), u("-"))
            a = a + (-rho * ufl.dot(u, ufl.dot(ufl.grad(v), w)) * ufl.dx
                     + rho * wn * ufl.dot(u_up, v("+") - v("-")) * ufl.dS)
        L = rho * k * ufl.inner(self.u, v) * ufl.dx + self.p * ufl.div(v) * ufl.dx
        if forcing is not None:
            dx_f = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 6})
            L = L + ufl.inner(forcing(x, self.t), v) * dx_f
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        walls = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        bc_u = fem.dirichletbc(fem.Function(self.V),
                               fem.locate_dofs_topological(self.V, tdim - 1, walls))
        opts = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
        self.predictor_problem = fpetsc.LinearProblem(
            a, L, bcs=[bc_u], u=self.u_tilde, petsc_options=opts,
            petsc_options_prefix=prefix + "predictor_")
        # projection: (u, φ) in RT × DG0
        Vz, _ = self.Z.sub(0).collapse()
        (uz, phi), (vz, q) = ufl.TrialFunctions(self.Z), ufl.TestFunctions(self.Z)
        a_proj = (rho * k * ufl.inner(uz, vz) * ufl.dx - phi * ufl.div(vz) * ufl.dx
                  - ufl.div(uz) * q * ufl.dx)
        L_proj = rho * k * ufl.inner(self.u_tilde, vz) * ufl.dx
        wall_z = fem.locate_dofs_topological((self.Z.sub(0), Vz), tdim - 1, walls)
        bc_z = fem.dirichletbc(fem.Function(Vz), wall_z, self.Z.sub(0))
        Qz, _ = self.Z.sub(1).collapse()
        pin = fem.locate_dofs_geometrical(
            (self.Z.sub(1), Qz), lambda xx: np.full(xx.shape[1], True))
        pins = [pin[0][:1], pin[1][:1]] if mesh.comm.rank == 0 else [pin[0][:0], pin[1][:0]]
        bc_p = fem.dirichletbc(fem.Function(Qz), pins, self.Z.sub(1))
        self.projection_problem = fpetsc.LinearProblem(
            a_proj, L_proj, bcs=[bc_z, bc_p], u=self.z, petsc_options=opts,
            petsc_options_prefix=prefix + "projection_")
        self._sub_u = np.asarray(self.Z.sub(0).collapse()[1]).reshape(-1)
        self._sub_p = np.asarray(self.Z.sub(1).collapse()[1]).reshape(-1)
        self.f_mass = fem.form(1.0 * ufl.dx(domain=mesh))
        self.timings = {"predictor": 0.0, "projection": 0.0}

    def set_initial(self, velocity, pressure) -> None:
        """Interpolate ``velocity(x)`` → (2, n) (m/s) and ``pressure(x)`` → (n) (Pa) at t = 0.

        The RT interpolant takes facet moments, so a divergence-free field stays (nearly)
        divergence-free; the first projection removes what is left.
        """
        self.u.interpolate(velocity)
        self.p.interpolate(pressure)

    def _solve(self, problem, name: str):
        t0 = time.perf_counter()
        problem.solve()
        reason = problem.solver.getConvergedReason()
        if reason < 0:
            raise RuntimeError(f"fluid alone, {name}: KSP diverged (reason {reason})")
        self.timings[name] += time.perf_counter() - t0

    def step(self) -> None:
        """Advance one step Δt: predictor, projection, pressure update."""
        self.t.value += self.dt
        self._solve(self.predictor_problem, "predictor")
        self._solve(self.projection_problem, "projection")
        self.u.x.array[:] = self.z.x.array[self._sub_u]
        self.p.x.array[:] += self.z.x.array[self._sub_p]
        self.u.x.scatter_forward()
        self.p.x.scatter_forward()

    def velocity_error(self, exact) -> float:
        """‖u − u_ex‖_L² for a UFL ``exact(x, t)`` at the current time (m²/s)."""
        x = ufl.SpatialCoordinate(self.mesh)
        e = self.u - exact(x, self.t)
        return self._norm(ufl.inner(e, e))

    def pressure_error(self, exact) -> float:
        """‖(p − p̄) − (p_ex − p̄_ex)‖_L² at the current time (Pa m), means over Ω removed."""
        x = ufl.SpatialCoordinate(self.mesh)
        comm = self.mesh.comm
        area = comm.allreduce(fem.assemble_scalar(self.f_mass), op=MPI.SUM)
        pe = exact(x, self.t)
        dx6 = ufl.Measure("dx", domain=self.mesh, metadata={"quadrature_degree": 6})

        def mean(expr):
            return comm.allreduce(fem.assemble_scalar(fem.form(expr * dx6)), op=MPI.SUM) / area

        e = (self.p - mean(self.p)) - (pe - mean(pe))
        return self._norm(e * e)

    def divergence(self) -> float:
        """Largest |∫_K ∇·u| over the cells (m²/s): zero up to the solver's round-off."""
        q = ufl.TestFunction(self.Q)
        b = fem.assemble_vector(fem.form(ufl.div(self.u) * q * ufl.dx))
        local = float(np.abs(b.array[: self.Q.dofmap.index_map.size_local]).max(initial=0.0))
        return self.mesh.comm.allreduce(local, op=MPI.MAX)

    def _norm(self, integrand) -> float:
        dx6 = ufl.Measure("dx", domain=self.mesh, metadata={"quadrature_degree": 6})
        val = fem.assemble_scalar(fem.form(integrand * dx6))
        return float(np.sqrt(self.mesh.comm.allreduce(val, op=MPI.SUM)))
