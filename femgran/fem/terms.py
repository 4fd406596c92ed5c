r"""The UFL terms of the lowest-order Raviart–Thomas / DG0 scheme (the MAC grid written in UFL).

Spaces (DESIGN.md §3.1): the solid velocity u in RTCF1 (one dof per facet, the normal flux
U_e = ∫_e u·n ds in m^2/s, oriented by DOLFINx's global facet orientation), the volume fraction
c and the packing pressure p in DQ0 (one value per cell).

Three facts about RTCF1 on a mesh of rectangles make this the staggered grid of the thesis:

- **facet values**: the normal component of a basis function is ±1/|e| on its own facet and 0
  on the others, so ∫_e X (v·n)(𝟙·n) ds, with 𝟙 the RT function whose dofs are all one, is
  X/|e| in the dof of facet e whatever its orientation (:func:`facet_probe`);
- **lumped mass**: at a cell vertex only the basis functions of the two facets through it are
  non-zero, and they are orthogonal, so the mass matrix with the vertex (trapezoidal)
  quadrature is diagonal, M_ee = ΔV_e/|e|^2 with ΔV_e half the area of the cells beside e: the
  MAC face mass in dof units (``tests/fem/test_operators.py`` checks both);
- **pointwise evaluation**: at the midpoint of a facet only that facet's basis function has a
  normal component, and at a vertex only the two facets through it contribute, so
  quadratures at facet midpoints and at vertices pick single dofs — the upwind momentum
  transport of the staggered control volumes can be written as forms
  (:func:`momentum_transport`).

On other cells (parallelograms, trapezoids) the same forms are consistent approximations; the
solver does not use them there. On triangles (RT1, :mod:`femgran.fem.solver`'s simplex path)
the facet-value probe, the packing operator, the donor-cell forms and B are the same forms
(RT1's normal component is ±1/|e| on its own facet and 0 on the others), the momentum
transport is :func:`momentum_transport_simplex` and the mass the two-point facet mass of the
solver (:meth:`femgran.fem.solver.FEMSolver._two_point_mass`).
"""

from __future__ import annotations

import numpy as np
import ufl

from femgran.closures.xp import UFL

__all__ = [
    "Measures",
    "donor_outflow",
    "donor_weights",
    "facet_probe",
    "momentum_transport",
    "momentum_transport_simplex",
    "outflow_rate",
    "packing_operator",
    "packing_rhs",
    "side_weights",
]


class Measures:
    """Integration measures of the scheme on ``mesh``.

    Attributes:
        dx: the default cell measure.
        dx_vertex: cell integral with the vertex (trapezoidal) rule: lumps the RT mass.
        dx_midpoints: cell integral at the four facet midpoints of the reference square,
            weight 1/4 each (exact for bilinear integrands in each direction).
        dS: interior facet measure with the one-point (midpoint) rule: every ``dS`` integrand
            of the scheme is a product of DQ0 values and RT normal components, constant
            along a facet, so one point is exact; UFL's estimated degree took two points and
            cost 18 % more per assembly of the joint pressure operator (9000 cells: 49 against
            60 ms with its right-hand side; the FEM–FV cross-checks unchanged).
        dS_full: interior facet measure with UFL's estimated degree, for integrands that vary
            along a facet (full RT traces: :func:`momentum_transport_simplex`).
        ds: exterior facet measure.
        dS_vertex, ds_vertex: facet integrals at the two facet end points, weight 1/2 each.
    """

    def __init__(self, mesh):
        vertex = {"quadrature_rule": "vertex", "quadrature_degree": 1}
        midpoint = {"quadrature_degree": 1}  # one Gauss point: the facet midpoint
        midpoints = {
            "quadrature_rule": "custom",
            "quadrature_points": np.array([[0.5, 0.0], [0.0, 0.5], [1.0, 0.5], [0.5, 1.0]]),
            "quadrature_weights": np.full(4, 0.25),
            "quadrature_degree": 2,
        }
        self.dx = ufl.Measure("dx", domain=mesh)
        self.dx_vertex = ufl.Measure("dx", domain=mesh, metadata=vertex)
        self.dx_midpoints = ufl.Measure("dx", domain=mesh, metadata=midpoints)
        self.dS = ufl.Measure("dS", domain=mesh, metadata=midpoint)
        self.dS_full = ufl.Measure("dS", domain=mesh)
        self.ds = ufl.Measure("ds", domain=mesh)
        self.dS_vertex = ufl.Measure("dS", domain=mesh, metadata=vertex)
        self.ds_vertex = ufl.Measure("ds", domain=mesh, metadata=vertex)


def facet_probe(interior, v, ones, n, m: Measures, exterior=None):
    """Linear form on the RT space whose entry at facet e is X_e/|e| (see the module docs).

    Args:
        interior: the value X on interior facets, a UFL expression of restricted quantities
            that is constant along each facet.
        v: the RT test function.
        ones: the RT function with all dofs equal to one.
        n: the facet normal.
        m: the measures.
        exterior: the value on exterior facets (unrestricted), or None for no exterior term.
    """
    form = interior * ufl.dot(v("+"), n("+")) * ufl.dot(ones("+"), n("+")) * m.dS
    if exterior is not None:
        form = form + exterior * ufl.dot(v, n) * ufl.dot(ones, n) * m.ds
    return form


def momentum_transport(u, v, g_centre, g_vertex, x_centre, n, m: Measures):
    r"""Upwind momentum transport of the staggered control volumes (Patankar, thesis A.2).

    The control volume of facet f is the two half cells beside it. Its interfaces are

    - inside a cell, the centre line parallel to f, shared with the opposite facet f' of the
      cell: mass flux F = ½(Φ_f + Φ_f'), the mean of the two facet mass fluxes, which is the
      cell-centre value of the RT mass flux G times the centre-line length;
    - across a facet e perpendicular to f, half of e on each side of the vertex of f, shared with
      the facet g of the neighbouring cell through the same vertex: mass flux ½(Φ_e + Φ_e'),
      the mean over the two collinear facets e, e' through the vertex, which is the vertex value
      of the lumped projection of G onto Q1.

    Each interface adds a_nb (u_P − u_nb) to the row of the facet that receives the flow,
    a_nb = max(F_in, 0) (upwind, Patankar's hybrid scheme without diffusion), so that with the
    mass term m/Δt added on the diagonal the rows are a_P u_P − Σ a_nb u_nb with
    a_P = Σ a_nb + m/Δt. At the facet midpoints (``dx_midpoints``) the component of u along
    r = x − x_c picks the facet's own dof, and u_f − u_f' = 2 (r·∇u r)/|r|² · |r| exactly (RTCF1
    is linear along r); at the vertices (``dS_vertex``) the component along the facet tangent
    picks the facets f (side +) and g (side −).

    Args:
        u: RT trial function.
        v: RT test function.
        g_centre: mass flux density G (kg/m^2/s) at the cell centres (DQ0 vector).
        g_vertex: lumped Q1 projection of G (kg/m^2/s).
        x_centre: cell centres (DQ0 vector, m).
        n: facet normal.
        m: the measures.

    Returns:
        The bilinear form (kg/s per m^2 of dof units, i.e. rows of M U/Δt).
    """
    x = ufl.SpatialCoordinate(u.ufl_function_space().mesh)
    r = x - x_centre
    rr = ufl.dot(r, r)
    # flux through the centre line toward f, ∝ G_c·r; the weight 1/4 |K| of the quadrature
    # point and the centre-line length cancel into the factor 4/|r|^4 (see the docstring)
    inflow = ufl.max_value(ufl.dot(g_centre, r), 0.0)
    cell = 4.0 * inflow * ufl.dot(r, ufl.dot(ufl.grad(u), r)) * ufl.dot(v, r) / rr**2
    t = ufl.as_vector((-n("+")[1], n("+")[0]))
    gn = ufl.dot(g_vertex("+"), n("+"))  # toward side −
    jump_t = ufl.dot(u("+") - u("-"), t)
    # the quadrature weight |e|/2 of each end point is the half facet the flux crosses
    facet = (ufl.max_value(-gn, 0.0) * jump_t * ufl.dot(v("+"), t)
             - ufl.max_value(gn, 0.0) * jump_t * ufl.dot(v("-"), t))
    return cell * m.dx_midpoints + facet * m.dS_vertex


def momentum_transport_simplex(u, v, g, n, m: Measures):
    r"""Upwind momentum transport of an RT1 velocity on triangles: the advective DG form.

    Σ_K ∫_K ((G·∇)u)·v dx + Σ_F ∫_F |G·n| (u_in − u_up)·v_in ds, with u_in the trace on the
    side the mass flux G enters and u_up the upstream trace (the upwind discontinuous-Galerkin
    form of the advective operator (G·∇)u, applied to the broken RT1 field; only the
    tangential component jumps). It vanishes on a uniform velocity, as the Patankar rows
    a_P u_P − Σ a_nb u_nb of :func:`momentum_transport` do, so a uniform fall is exact; with
    M/Δt on the diagonal it is the implicit upwind step of the staggered control volumes, but
    not an M-matrix.

    Args:
        u: RT trial function.
        v: RT test function.
        g: the facet mass fluxes γ c_up U as an RT function (kg/m^2/s as a field).
        n: facet normal.
        m: the measures.
    """
    cell = ufl.dot(ufl.dot(ufl.grad(u), g), v)
    gn = ufl.dot(g("+"), n("+"))  # toward side −
    facet = (ufl.max_value(gn, 0.0) * ufl.dot(u("-") - u("+"), v("-"))
             + ufl.max_value(-gn, 0.0) * ufl.dot(u("+") - u("-"), v("+")))
    return cell * m.dx + facet * m.dS_full


def donor_weights(un, cp, cm, share_plus, share_minus, xp=UFL, empty=None):
    """Donor weights (ω⁺, ω⁻) of facets from their flux sign and the fractions on both sides.

    The core of :func:`side_weights` for UFL expressions (``xp`` = :data:`UFL`) and for arrays
    of facets (``xp`` = :data:`NP`, :mod:`femgran.fem.joint`): ``un`` is the facet flux from
    side + to side − (only its sign is used), ``cp``, ``cm`` the fractions of the two cells
    relative to the packing limit, ``share_plus``, ``share_minus`` the weight a packed receiving
    cell sees (1 or 0 for one species; a species' share Xα for several). With ``empty`` (a
    fraction of c*: the donor inflow rule, ``numerics.fem.inflow = "donor"``) the receiving
    cell sees its share only where the donor holds at most ``empty``; a fed donor's inflow
    counts at c_up/c* (the FV ``_side_weights``).
    """
    plus_donor = xp.or_(xp.gt(un, 0.0), xp.and_(xp.eq(un, 0.0), xp.gt(cp, cm)))
    minus_donor = xp.or_(xp.lt(un, 0.0), xp.and_(xp.eq(un, 0.0), xp.gt(cm, cp)))
    c_up = xp.where(minus_donor, cm, cp)
    if empty is not None:
        fed = xp.gt(c_up, empty)
        share_plus, share_minus = xp.where(fed, 0.0, share_plus), xp.where(fed, 0.0, share_minus)
    w_plus = xp.where(plus_donor, c_up, xp.maximum(c_up, share_plus))
    w_minus = xp.where(minus_donor, c_up, xp.maximum(c_up, share_minus))
    return w_plus, w_minus


def side_weights(c, u_dir, n, c_star: float, packed: float, empty=None):
    """Donor weights of each facet as seen by its + and − cells (the FV ``_side_weights``).

    The donor cell sees its exact outflow c_up/c*; the receiving cell sees c_up/c*, or 1 when it
    is packed (c >= ``packed`` c*), because a facet falling onto a packed cell from an emptier
    one carries the upper half of that cell's weight, which its pressure must hold. Inflow is
    then over-counted, never under-counted, so no cell can overfill. With ``empty`` (the donor
    inflow rule, :func:`donor_weights`) the weight 1 is kept for empty donors only.

    The donor is given by the sign of u_dir·n; where it is zero the fuller cell is the donor,
    and with equal fractions neither (both sides see max(c_up/c*, packed)), so that the weights
    do not depend on which cell DOLFINx calls +.

    Returns:
        (ω⁺, ω⁻), UFL expressions on interior facets.
    """
    un = ufl.dot(u_dir("+"), n("+"))
    cp, cm = c("+") / c_star, c("-") / c_star
    packed_p = ufl.conditional(ufl.ge(cp, packed), 1.0, 0.0)
    packed_m = ufl.conditional(ufl.ge(cm, packed), 1.0, 0.0)
    return donor_weights(un, cp, cm, packed_p, packed_m, empty=empty)


def packing_operator(p, q, d, weights, scale, n, m: Measures):
    r"""L p: weighted outflow of each cell per unit pressure, L = B_ω D Bᵀ.

    With the SIMPLEC correction U_e = Û_e + D_e (p⁺ − p⁻) (in the direction + → −) and the
    side-weighted divergence (B_ω U)_K = Σ_e ω_{K,e} (outflow of K through e), row K of
    L is Σ_e D_e ω_{K,e} (p_K − p_other). D is an RT function whose dofs are D_e, so that
    |D·n| |e| = D_e. Rows are multiplied by ``scale`` (Δt/|K|): the LCP is then written in
    fractions of c* per step.
    """
    wp, wm = weights
    dn = abs(ufl.dot(d("+"), n("+")))
    return dn * (wp * scale("+") * q("+") - wm * scale("-") * q("-")) * (p("+") - p("-")) * m.dS


def packing_rhs(u_hat, q, weights, room, scale, n, m: Measures):
    r"""The LCP's constant part q = room + B_ω Û, row-scaled like :func:`packing_operator`.

    Free room (c* − c)ΔV/(c*Δt) of each cell plus its weighted outflow for the predicted
    velocity.

    Args:
        u_hat: the predicted RT velocity (without pressure).
        q: DQ0 test function.
        weights: (ω⁺, ω⁻) from :func:`side_weights`.
        room: (c* − c)/(c* Δt) (1/s), a DQ0 expression.
        scale: Δt/|K| (DQ0 function), see :func:`packing_operator`.
        n: facet normal.
        m: the measures.
    """
    wp, wm = weights
    un = ufl.dot(u_hat("+"), n("+"))
    return (scale * room * q * m.dx
            + un * (wp * scale("+") * q("+") - wm * scale("-") * q("-")) * m.dS)


def donor_outflow(c, u, q, n, m: Measures):
    """Net donor-cell outflow of c from each cell, Σ_e U_e c_up (m^2/s): DG0 upwind flux form.

    Walls carry no flux (u·n = 0 there), so there is no exterior term.
    """
    un = ufl.dot(u("+"), n("+"))
    c_up = ufl.conditional(ufl.ge(un, 0.0), c("+"), c("-"))
    return un * c_up * (q("+") - q("-")) * m.dS


def outflow_rate(u, q, n, m: Measures):
    """Σ_out ∫_e max(u·n_K, 0) ds of each cell K (m^2/s): what its outflow takes per unit time.

    Δt times it over |K| is the outflow Courant number of the donor-cell transport, the
    fraction of a cell's content that leaves in one step (above 1, c turns negative).
    """
    un = ufl.dot(u("+"), n("+"))
    return (ufl.max_value(un, 0.0) * q("+") + ufl.max_value(-un, 0.0) * q("-")) * m.dS
