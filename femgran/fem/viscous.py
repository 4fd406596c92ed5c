r"""The regularised Coulomb stress as an implicit viscous step (DESIGN.md §2, §3.1 item 3).

Two forms of the law, selected by ``physics.coulomb`` with ``numerics.fem.friction =
"regularised"``: the frame-indifferent tensor form (``tensor``, below) and the thesis's
component form in the lab frame (``thesis``, see *The component form* at the end). Both are
written here once, as component weights W of a strain measure G (:meth:`ViscousStep.weights`):
the viscous energy density is Σ_ij W_ij G_ij², the stress τ_ij = W_ij G_ij.

The tensor (Drucker–Prager) form of the Coulomb stress, τ = μ p D(u)/|D(u)|, regularised as a
viscosity, τ = 2 η D(u), with

    η = (c/c*) clip(μ p/|γ̇|_reg, η_min, η_max),   |γ̇|_reg = √(γ̇² + δ²),

μ = tan φ (rheology ``coulomb``) or μ(I) = μs + Δμ I/(I0 + I), I = d|γ̇|/√(p/ρs) (``mu_i``),
γ̇ the shear rate of the thesis (:func:`femgran.closures.kinetic.shear_rate`), η_min the
grain-scale floor ρ √g d^(3/2) (:func:`femgran.closures.kinetic.viscosity_floor`) unless the
scene gives one, and the fill fraction c/c* mixing η with the zero viscosity of the dry
ambient in partly filled cells. η is Picard-lagged: it is computed from the last iterate of
the step and the step solves

    (M/Δt + K(η) + W(β)) U = M U*/Δt,

with M the lumped RTCF1 mass, K the viscous operator and W the Coulomb wall friction.

**The discrete strain.** On a mesh of rectangles an RTCF1 field has u_x linear in x and
constant in y in each cell (and u_y the converse): the broken gradient holds only the normal
strains ∂u_x/∂x, ∂u_y/∂y, and the shear lives entirely in the tangential jumps across facets.
A symmetric interior-penalty form ∫ 2η D_h(u):D_h(v) + σ η/h [[u_t]]·[[v_t]] penalises the
jumps of u_x and u_y separately, so its energy is η((∂u_x/∂y)² + (∂u_y/∂x)²) instead of
η(∂u_x/∂y + ∂u_y/∂x)²: a rigid rotation carries stress, the form is not frame-indifferent.
(Its consistency terms {2η D_h(u)n}·[[v_t]] vanish on rectangles, so they cannot fix it.)

So the strain is split where RTCF1 holds it:

- **normal strains in the cells**: the broken symmetric gradient sym ∇_h u (constant per cell);
- **shear at the vertices**: the lumped (vertex-quadrature) lifting of the jumps,

      L_v = (1/A_v) Σ_{facets F ∋ v} (|F|/2) sym([[u]]_F ⊗ n_F),   [[u]] = u⁻ − u⁺, n = n⁺,

  a Q1 tensor per vertex. At an interior vertex of the rectangular grid it is exactly the MAC
  strain ½(Δu_x/Δy + Δu_y/Δx) between the four facets through the vertex: zero for a rigid
  rotation, γ̇/2 for a simple shear γ̇.

The viscous energy is Σ_K 2η_K |K| D_K:D_K + Σ_v 2η_v A_v L_v:L_v, i.e. the operator

    K(η) = ∫ 2η_K sym ∇_h u : sym ∇_h v dx + Sᵀ diag(2η_v/A_v) S,

with S the jump-lifting matrix (Q1 tensor × RTCF1, assembled once). This is the staggered-grid
discretisation of div(2ηD) — the FV scheme's, and the RTCF1/DQ0 prototype's of DESIGN.md §3.1 —
written as a tensor construction, so it is frame-indifferent for any orientation of the
rectangles. Walls are free-slip for the viscous stress (no jump term on exterior facets).

**Coulomb walls.** A boundary term with the same regularised law,
∫ β (u·t)(v·t) ds, β = μ_w p_w/√(u_t² + δ_w²), at the wall vertices (vertex quadrature: one
diagonal entry per wall-adjacent facet), with δ_w = δ h (the wall slip rate u_t/h at the
sign width δ) and p_w the wall pressure at the wall vertex (the mean of its cells, plus the
weight of the half cell between the cell centres and the bed at the bed). The solver loads
the walls by max(p, overburden) — the weight above is the bed's normal stress — and η by
:func:`rheology_pressure`.

**No-slip walls** (``boundary.solid_wall = "no-slip"``, the established μ(I) solvers' bed):
the same boundary term with β = η(γ̇_w)/(Δn/2), the bulk law's viscosity at the wall shear
rate γ̇_w = |u_t|/(Δn/2) of the wall-adjacent velocity half a cell from the resting wall
(:meth:`ViscousStep._no_slip`), loaded as the Coulomb walls. Under refinement it converges
where the Coulomb bed's rate-independent slip does not (the runout table below).

**The pressure of η.** p in η is p_η = max(p, ½ ρ|g|Δy (1 − c_above/c*)):
the LCP's packing pressure, or in a loose surface cell the weight of its own grains. Loading
η by the overburden (the weight above), as the friction projection does, holds the
collapsing column: near a free face the mean stress is about half the overburden, and
tan 26° ≈ ½ (:func:`rheology_pressure` has the measurements).

**The strain rate of η.** The velocity whose strain sets η is that of the grains
(:meth:`ViscousStep.material_velocity`): a facet with an (almost) empty cell on one side,
e.g. the top facet of a partly filled surface cell, falls freely and moves no material; its
velocity is replaced by the opposite facet's of the fuller cell, blended by the fill ratio
of the two cells. Without it the free fall reads as fast shear at the vertices of the packed
cells under the surface, η drops there and a 20° heap slides (0.1–0.4 m/s measured).

**η at cells and vertices.** The cell viscosity uses the cell strain sym ∇_h u plus the mean
of L over the cell's vertices; the vertex viscosity uses L_v plus the vertex mean of the cell
strains (one lumped projection of the full distributional strain). Pressure and fill fraction
at a vertex are the means over its cells.

**On triangles** (RT1, :mod:`femgran.fem.solver`'s triangle path) the same forms run with P1
tensors at the vertices and DG0 in the cells; RT1 is u = a + b x in a cell, so its broken
gradient is isotropic (b I) and all shear lives in the lifting of the tangential jumps.
The material velocity extrapolates the fuller cell's mean velocity (a triangle has no opposite
facet, :meth:`ViscousStep._build_material_simplex`), and the solver loads the bed's Coulomb
term by cos²θ max(p_w, weight above) (``p_bed`` of :meth:`ViscousStep.update`).

**Measured, not adopted.** The deviatoric operator ∫ 2η dev D(u):dev D(v) with
|γ̇| = √(2 D′:D′) (removing the bulk viscosity of the compressible grains) made the a = 2
column run out less (2.07 against 2.46 x0 at 2 cm, η loaded by p where packed and the
overburden elsewhere) and a 20° heap slide (0.05–0.16 m/s, with every load tried);
|γ̇| = √(2 D:D) (the norm) instead of the thesis's invariant (2√|det D| in 2-D, 0 for
uniaxial strain): 20° heap at rest with both, runout 2.76 x0 at 1 cm with the load
max(p, ½ ρ|g|Δy) (this module's load without the exposure factor: 2.92 x0, a figure not
reproduced since: 2.58, see below).

**The runout against the peer solver (measured on d89f4f0, DESIGN.md §3.1 item 3).** The dry
a = 2 column of the slow rung in tests/fem/test_tensor_rheology.py (Δt = 1 ms, runout in x0 at
t = 1 s), one change at a time from the scene's μ(I) (μs = tan φ = tan 26°, Δμ = 0.26,
I0 = 0.279) and Coulomb walls (tan φ_w = tan φ); the command is ``femgran run set1 --backend
fem --set physics.fluid=none --set physics.collisions=false --set physics.coulomb=tensor --set
numerics.fem.friction=regularised --set physics.rheology=mu_i --set initial.aspect_ratio=2
--set initial.x0=0.1 --set geometry.length=0.8 --set numerics.fem.h=H --set
numerics.fem.dt=0.001 --set time.t_end=1.0`` plus the ``--set`` of the row; the other rows
patched the named function for the run. "Bed as the bulk" is the peer's no-slip bed: β of the
bed vertices in :meth:`ViscousStep.update` replaced by 2η_w/h, η_w = fill_v clip(μ(I_w) p_w/
√(γ̇_w² + δ²), η_min, η_max) with γ̇_w = 2|u_t|/h (the bottom row's velocity at h/2 over a
resting bed), I_w from γ̇_w and the bed load p_w, μ_w = μs with constant friction; the side
walls kept their Coulomb term. "Lagrée" is the μ(I) of Lagrée, Staron and Popinet (2011, the
Gerris column collapses): μs = 0.32 (``species[0].friction_angle=17.745``), Δμ = 0.28, I0 = 0.4
(``physics.mu_i.dmu=0.28``, ``physics.mu_i.i0=0.4``).

======================================================== ====== ====== ======
change                                                   2 cm   1 cm   0.5 cm
======================================================== ====== ====== ======
none                                                     2.40   2.58   2.89
η loaded by p alone (:func:`rheology_pressure` → p)      2.29   2.54   -
bed as the bulk                                          2.56   2.55   -
bed Coulomb with μ(I_w) instead of tan φ_w               2.37   -      -
left wall frictionless (loaded by max(p, overburden))    2.45   2.64   -
|γ̇| = √(2 D:D) instead of 2√|det D|                      2.34   2.55   -
deviatoric operator (FORMS: dev sym)                     -      2.33   -
strain of the RT velocity (no :meth:`material_velocity`) 2.47   2.56   -
no fill mixing (η unscaled where c > 1e-3 c*)            2.15   -      -
I with the bulk density γ c* instead of γ                2.42   -      -
Δt = 2.5 ms                                              -      2.61   -
the viscous solve by MUMPS instead of PETSc's LU         -      2.58   -
constant friction (``physics.rheology=coulomb``)         2.49   2.88   3.37
constant friction, bed as the bulk                       2.80   3.07   -
μs = tan 20.9° (``species[0].friction_angle=20.9``)      2.87   3.42   4.03
μs = tan 20.9°, no momentum transport                    2.65   -      -
μs = tan 20.9°, bed as the bulk                          3.02   3.09   3.12
Lagrée                                                   3.45   4.34   -
Lagrée, bed as the bulk                                  3.54   3.61   3.68
Lagrée, ``boundary.solid_wall=no-slip`` (every wall)     3.53   3.60   3.67
======================================================== ====== ====== ======

Read: (1) the stress magnitude is right (τ_xy = μ p in simple shear to 5e-12, test (3a)), and no
choice of the scheme moves the runout at 2 or 1 cm by more than 0.25 x0. (2) The parameters do:
μ(I) ≥ μs, so with μs = tan φ μ(I) cannot run out farther than the constant friction tan φ (2.58
< 2.88 at 1 cm), but the peer's μ(I) ran out farther than its constant friction (3.89 against
3.45 x0), the prototype's too (3.64 against 3.05): their μs was below tan 26°. (3) The Coulomb
bed makes the runout grow under refinement (+0.18, +0.31 x0 per halving; +0.39, +0.49 with
constant friction; +0.55, +0.61 with μs = tan 20.9°; +0.89 with Lagrée's), the bed as the bulk
converges (μs = tan 20.9°: +0.07, +0.03). (4) With the bed as the bulk, constant friction gives
3.07 at 1 cm against the prototype's 3.05, and Lagrée's μ(I) 3.61 / 3.68 at 1 / 0.5 cm against
its 3.64 / 3.76: the prototype and, presumably, the peer ran a no-slip bed and Lagrée's
parameters. ``boundary.solid_wall = "no-slip"`` (:meth:`ViscousStep._no_slip`) is that bed on
every wall; the slow rung runs it with Lagrée's parameters.

**The component form** (``physics.coulomb = "thesis"``, thesis eqs. 2.20/2.27 and 2.49:
τ_ij = s_ij p tan φ, s_ij = sgn(∂u_i/∂x_j), off-diagonal only) regularised the same way: the
strain measure is the full velocity gradient G = ∇u (cells: the broken gradient ∇_h u; vertices:
the lifting (1/A_v) Σ_F (|F|/2) [[u]]_F ⊗ n_F, not symmetrised), in the components of the *lab
frame* of the mesh coordinates, and

    τ_01 = η_01 G_01,  η_01 = (c/c*) clip(μ p/√(G_01² + δ²), η_min, η_max),  τ_10 likewise,
    τ_00 = τ_11 = 0,

an anisotropic viscosity (W = [[0, η_01], [η_10, 0]]), i.e. τ_01 = μ p G_01/√(G_01² + δ²)
between the bounds. μ(I) takes I from |G_ij|. The walls keep the Coulomb term above (a law of
the wall tangent). In simple shear along the lab axes τ_01 equals the tensor form's, but
nothing ties the lab axes to the flow: on a channel turned by θ (``geometry.rotation``) the
off-diagonal components of the lab frame mix the channel's normal and shear strains, and the
answer changes (tests/fem/test_frame_indifference.py measures by how much). This is the thesis
form's frame dependence (DESIGN.md §2). The thesis form as the friction *projection*
(:mod:`femgran.fem.friction`, ``numerics.fem.friction = "projection"``) acts on the links of
the mesh instead, so it follows the mesh: on a rotated structured channel it gives the
unrotated answer by construction and cannot show the dependence.
"""

from __future__ import annotations

import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.closures import kinetic
from femgran.fem.friction import _drop_small
from femgran.fem.lcp import PARALLEL_DIRECT, set_options
from femgran.meshing import TAGS

__all__ = ["ViscousStep", "jump_lifting", "rheology_pressure", "DEFAULT_OPTIONS", "FORMS"]

#: The two Coulomb forms of the step (``physics.coulomb``) and their strain measure G(∇u).
FORMS = {"tensor": ufl.sym, "thesis": lambda grad: grad}

#: Default options of the viscous solve: the matrix is symmetric positive definite but its
#: viscosity spans η_min .. η_max (1e5 Pa s): a direct solve, as in the prototype — PETSc's LU
#: in serial, on several ranks every rank's LU of the gathered system
#: (:data:`femgran.fem.lcp.PARALLEL_DIRECT`; MUMPS took 18.1 s against 11.7 s for the
#: friction phase of the dry a = 2 column, 1 cm cells, to 0.2 s on 2 ranks, loaded machine).
DEFAULT_OPTIONS: dict[str, object] = {
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "petsc",
}


def rheology_pressure(p, c_above, weight_density, dy: float, c_star: float) -> np.ndarray:
    """The pressure that loads η (Pa): p_η = max(p, ½ ρ|g| Δy (1 − c_above/c*)).

    The LCP's packing pressure p where the grains are in contact; in a loose cell at the free
    surface (p = 0: a partly filled cell, a surface row loosened by numerical dilation) the
    weight of its own grains on their base, ½ ρ|g|Δy, times its exposure 1 − c_above/c* (1
    under an empty cell, 0 under a full one), so that loose cells inside the body (a dilating
    failure zone, the flowing layer) keep the thesis's switch: no contact, no pressure.

    Measured (DESIGN.md §3.1; dry a = 2 column, μ(I), Δt = 1 ms, runout at t = 1 s unless
    stated; 20° heap and launched block (wall 26° = φ) of tests/fem/test_tensor_rheology.py,
    1 cm cells; all with :meth:`ViscousStep.material_velocity` and the walls loaded by
    max(p, overburden)):

    ====================================== ============ ============ ========= ============
    load of η                              runout 2 cm  runout 1 cm  20° heap  block decel
    ====================================== ============ ============ ========= ============
    max(p, overburden) (before, no         1.84         1.89 (1.5 s) rests     4.77
    material velocity)
    p where packed, overburden elsewhere   2.46 (1.5 s) 2.53         rests     -
    p + overburden of all loose cells      -            1.81 (1.5 s) rests     4.76
    p + overburden of loose surface cells  -            2.12         rests     4.74
    p alone                                2.73         3.18         slides    -
    this (0.5 cm: 2.89)                    2.40         2.92         rests     4.52
    ====================================== ============ ============ ========= ============

    (g tan φ = 4.785 m/s²; with the walls also loaded by this p_η the block decelerates at
    3.85 m/s².) Re-measured on d89f4f0 and on ae12ee8 (the commit that brought this load):
    this load 2.40 / 2.58 / 2.89 x0 at 2 / 1 / 0.5 cm, p alone 2.29 / 2.54 at 2 / 1 cm; the
    table's 2.92 and 3.18 at 1 cm and 2.73 at 2 cm are not reproduced (the module docs' runout
    table has the measurements and the command).

    The overburden is about twice the mean stress near a free face (σ_xx = 0 there, so
    p ≈ σ_yy/2), and μ·overburden ≈ tan 26° ρ g z holds the face: the column stands.

    Args:
        p: packing pressure of the owned cells (Pa).
        c_above: volume fraction of the cell above each (-).
        weight_density: ρ|g| = γ c |g| of the owned cells (N/m³).
        dy: row height Δy (m).
        c_star: packing c* (-).
    """
    exposure = np.clip(1.0 - c_above / c_star, 0.0, 1.0)
    return np.maximum(p, 0.5 * weight_density * dy * exposure)


def cell_above(overburden, values: np.ndarray) -> np.ndarray:
    """Values of the cell above every owned cell (0 above the top row), structured channel.

    Args:
        overburden: the solver's :class:`femgran.fem.friction.Overburden` (its column and
            row indices, grid shape and communicator).
        values: values at the owned cells.
    """
    grid = np.zeros(overburden.shape)
    np.add.at(grid, (overburden.column, overburden.row), values)
    total = np.empty_like(grid)
    overburden.comm.Allreduce(grid, total, op=MPI.SUM)
    above = np.zeros_like(total)
    above[:, :-1] = total[:, 1:]
    return above[overburden.column, overburden.row]


def jump_lifting(u, psi, m, strain=ufl.sym):
    """Bilinear form Σ_F ∫_F G([[u]] ⊗ n):ψ at the facet end points (Q1 tensor × RT).

    Divided by the lumped vertex area it is the vertex shear strain L_v of the module docs
    (``strain`` G: sym for the tensor form, the identity for the component form, :data:`FORMS`).
    """
    n = ufl.FacetNormal(u.ufl_function_space().mesh)
    jump = strain(ufl.outer(u("-") - u("+"), n("+")))
    return ufl.inner(jump, psi("+")) * m.dS_vertex


def cell_strain(u, psi, m, strain=ufl.sym):
    """Bilinear form ∫ G(∇_h u) : ψ with the vertex rule (the cells' normal strains)."""
    return ufl.inner(strain(ufl.grad(u)), psi) * m.dx_vertex


class ViscousStep:
    """The implicit viscous step of the regularised Coulomb stress on the RTCF1 velocity.

    The tensor form, or the thesis's component form in the lab frame (``params["coulomb"]``,
    module docs).

    Args:
        V: the RTCF1 space; bc: its wall condition (zero normal flux).
        m: the measures (:class:`femgran.fem.terms.Measures`).
        facet_tags: the channel's facet tags (:data:`femgran.meshing.TAGS`).
        params: dict with ``coulomb`` (``tensor``|``thesis``, :data:`FORMS`; default
            ``tensor``), ``mu_s``, ``mu_wall`` (-), ``rheology`` (``coulomb``|``mu_i``),
            ``dmu``, ``i0`` (-), ``diameter`` (m), ``grain_density`` (kg/m³), ``c_star`` (-),
            ``eta_min``, ``eta_max`` (Pa s), ``delta`` (1/s), ``h`` (m), ``dt`` (s), ``wall``
            (``coulomb``: the walls' Coulomb term, default; ``no-slip``: walls sheared by the
            bulk law, :meth:`_no_slip`).
        prefix, options: PETSc options prefix and options of the solve.
    """

    def __init__(self, V, bc, m, facet_tags, params: dict, prefix: str, options: dict | None):
        self.V, self.bc, self.m = V, bc, m
        self.prm = {"coulomb": "tensor", **params}
        self.form = self.prm["coulomb"]
        G = FORMS[self.form]
        mesh = V.mesh
        self.comm = mesh.comm
        n = ufl.FacetNormal(mesh)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        self.simplex = mesh.topology.cell_type == dolfinx.mesh.CellType.triangle
        lagrange = "P" if self.simplex else "Q"
        T1 = fem.functionspace(mesh, (lagrange, 1, (2, 2)))
        T0 = fem.functionspace(mesh, ("DQ", 0, (2, 2)))
        P = fem.functionspace(mesh, (lagrange, 1))
        Q = fem.functionspace(mesh, ("DQ", 0))
        self.T1, self.T0, self.P, self.Q = T1, T0, P, Q
        psi = ufl.TestFunction(T1)
        phi = ufl.TestFunction(P)
        # S: the jump lifting (walls: columns of the wall dofs dropped, the normal flux is 0)
        S = dolfinx.fem.petsc.assemble_matrix(fem.form(jump_lifting(u, psi, m, G)), bcs=[bc])
        S.assemble()
        self.S = _drop_small(S, 1.0e-9 * S.norm(PETSc.NormType.INFINITY))
        Sc = dolfinx.fem.petsc.assemble_matrix(fem.form(cell_strain(u, psi, m, G)), bcs=[bc])
        Sc.assemble()
        Sc = _drop_small(Sc, 1.0e-9 * Sc.norm(PETSc.NormType.INFINITY))
        self.S_full = Sc.copy()
        self.S_full.axpy(1.0, self.S, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        Sc.destroy()
        self._nt = T1.dofmap.index_map.size_local * T1.dofmap.index_map_bs
        self._np = P.dofmap.index_map.size_local
        self._nq = Q.dofmap.index_map.size_local
        self.area = _assemble_local(
            fem.form(ufl.inner(ufl.as_matrix([[1.0, 1.0], [1.0, 1.0]]), psi) * m.dx_vertex)
        )
        self._area_p = _assemble_local(fem.form(phi * m.dx_vertex))
        # walls: tangential velocity at the wall vertices, u_t = (Tw U)/(∫ψ ds)
        t = ufl.as_vector((-n[1], n[0]))
        self.Tw = dolfinx.fem.petsc.assemble_matrix(
            fem.form(ufl.dot(u, t) * phi * m.ds_vertex), bcs=[bc]
        )
        self.Tw.assemble()
        self._wall_len = _assemble_local(fem.form(phi * m.ds_vertex))
        self.on_wall = self._wall_len[: self._np] > 0
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        bed_facets = np.concatenate(
            [facet_tags.find(TAGS["bottom"]), facet_tags.find(TAGS["slope_bed"])]
        )
        bed = fem.locate_dofs_topological(P, tdim - 1, bed_facets)
        self.bed = np.zeros(self._np, dtype=bool)
        self.bed[bed[bed < self._np]] = True
        # the bed's cos²θ = n_y² at its vertices (the normal stress of a weight per unit
        # horizontal length, p_bed of update); the mean over the walls through the vertex
        self.bed_cos2 = np.where(
            self.bed,
            _assemble_local(fem.form(n[1] ** 2 * phi * m.ds_vertex))[: self._np]
            / np.where(self.on_wall, self._wall_len[: self._np], 1.0),
            0.0,
        )
        self.vertex_x = P.tabulate_dof_coordinates()[: self._np, :2]
        # coefficients of the cell and wall terms: the cells' component weights W (Pa s)
        self.weight_c = fem.Function(T0)
        self.beta = fem.Function(P)
        self.lift = fem.Function(T1)  # L_v of the last iterate
        self.u_k = fem.Function(V)
        self.strain_c = fem.Function(T0)
        self._strain_expr = fem.Expression(
            G(ufl.grad(self.u_k)) + self.lift, T0.element.interpolation_points
        )
        self._cell = fem.Function(Q)
        self.f_vertex_mean = fem.form(self._cell * phi * m.dx_vertex)
        a = (
            ufl.inner(ufl.elem_mult(self.weight_c, G(ufl.grad(u))), G(ufl.grad(v))) * m.dx
            + self.beta * ufl.dot(u, t) * ufl.dot(v, t) * m.ds_vertex
        )
        self.f_cell_wall = fem.form(a)
        self.R = dolfinx.fem.petsc.assemble_matrix(self.f_cell_wall, bcs=[self.bc])
        self.R.assemble()
        # Sᵀ diag(w) S with Sᵀ explicit (reused every step)
        self._St = self.S.transpose(PETSc.Mat())
        self._St_w = self._St.copy()
        self._w = self.S.createVecLeft()
        self.K = self._St_w.matMult(self.S)
        self.A = self.R.copy()
        self.A.axpy(1.0, self.K, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        self._y = self.S.createVecLeft()
        self._yp = self.Tw.createVecLeft()
        self._rhs = self.A.createVecLeft()
        self._sol = self.A.createVecRight()
        self._diag = self.A.createVecLeft()
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(self.A)
        parallel = PARALLEL_DIRECT if self.comm.size > 1 else {}
        opts = {**DEFAULT_OPTIONS, **parallel, **(options or {})}
        set_options(prefix, opts, ksp.setFromOptions)
        self.ksp = ksp
        self.last = {}  # diagnostics of the last update (η ranges)
        if self.simplex:
            self._build_material_simplex(n)
        else:
            self._build_material_sides()

    def _build_material_sides(self) -> None:
        """For every owned inner facet: its two cells and the opposite facet in each."""
        V = self.V
        dm = V.dofmap.list  # local dofs 0..3 of a quadrilateral: bottom, left, right, top
        opposite = dm[:, [3, 2, 1, 0]]
        cells = np.repeat(np.arange(dm.shape[0], dtype=np.int32), 4)
        dof, opp = dm.ravel(), opposite.ravel()
        order = np.argsort(dof, kind="stable")
        dof, opp, cells = dof[order], opp[order], cells[order]
        nv = V.dofmap.index_map.size_local
        first = np.searchsorted(dof, np.arange(nv))
        count = np.searchsorted(dof, np.arange(nv), side="right") - first
        self._inner = np.flatnonzero(count == 2)  # owned facets with a cell on either side
        k = first[self._inner]
        qdof = self.Q.dofmap.list[:, 0]  # the DQ0 dof of every local cell
        self._side_cell = (qdof[cells[k]], qdof[cells[k + 1]])
        self._side_opp = (opp[k], opp[k + 1])
        # the RT dofs of the field ±(1, 0) or ±(0, 1) normal to each facet: ±|e|, with the sign
        # of the dof's orientation, so that U_o a_e/a_o carries facet o's velocity to facet e
        axis = fem.Function(V)
        axis.interpolate(lambda x: np.vstack([np.ones_like(x[0]), np.ones_like(x[0])]))
        self._axis = axis.x.array.copy()
        self._c_local = fem.Function(self.Q)
        self.u_material = fem.Function(V)

    def _build_material_simplex(self, n) -> None:
        """On triangles: the blended facet velocity of :meth:`material_velocity` as a form.

        A triangle has no opposite facet; the grains' velocity extrapolated across a facet is
        the fuller cell's mean velocity (the RT1 field at its centroid, a DQ0 vector), so the
        facet's normal flux becomes |e| (w u·n + (1 − w) ū_full·n) with w = c_min/c_max: the
        entry of ∫_e X (v·n⁺) ds is ±X, times |e| the RT dof of the constant normal value X.
        """
        V, mesh = self.V, self.V.mesh
        self._c_local = fem.Function(self.Q)
        self.u_material = fem.Function(V)
        self._u_in = fem.Function(V)
        self._u_mean = fem.Function(fem.functionspace(mesh, ("DQ", 0, (2,))))
        c, u, ub = self._c_local, self._u_in, self._u_mean
        v = ufl.TestFunction(V)
        hi = ufl.max_value(c("+"), c("-"))
        w = ufl.conditional(ufl.gt(hi, 0.0), ufl.min_value(c("+"), c("-")) / hi, 1.0)
        full = ufl.conditional(ufl.ge(c("+"), c("-")), ub("+"), ub("-"))
        value = w * ufl.dot(u("+"), n("+")) + (1.0 - w) * ufl.dot(full, n("+"))
        self._f_material = fem.form(value * ufl.dot(v("+"), n("+")) * self.m.dS)
        length = fem.Function(V)
        ones = fem.Function(V)
        ones.x.array[:] = 1.0
        length.x.array[:] = 1.0 / _assemble_local(
            fem.form(
                ufl.dot(v("+"), n("+")) * ufl.dot(ones("+"), n("+")) * self.m.dS
                + ufl.dot(v, n) * ufl.dot(ones, n) * self.m.ds
            )
        )
        self._length = length.x.array.copy()

    def material_velocity(self, U: fem.Function, c_cell: np.ndarray) -> fem.Function:
        """The velocity of the grains for the strain rate of η (module docs).

        A facet between a cell with grains and an (almost) empty one has a velocity that moves
        no material (e.g. the top facet of a partly filled surface cell falls freely); as
        strain it would read as a large compaction of that cell and, through the vertex
        means, as fast shear of the packed cells beside it. Each facet's velocity is blended,
        with weight w = c_min/c_max of its two cells, with the velocity of the opposite facet
        of the fuller cell (zero-gradient extrapolation of the grains' velocity): unchanged
        between cells of equal fill, extrapolated where one side is empty.
        """
        cf = self._c_local
        cf.x.array[: self._nq] = c_cell
        cf.x.scatter_forward()
        if self.simplex:
            self._u_in.x.array[:] = U.x.array
            self._u_mean.interpolate(self._u_in)
            out = self.u_material
            # walls: zero normal flux, the interior-facet form leaves them 0
            out.x.array[:] = _assemble_local(self._f_material) * self._length
            return out
        c = cf.x.array
        c0, c1 = c[self._side_cell[0]], c[self._side_cell[1]]
        hi = np.maximum(c0, c1)
        w = np.where(hi > 0, np.minimum(c0, c1) / np.where(hi > 0, hi, 1.0), 1.0)
        o = np.where(c0 >= c1, self._side_opp[0], self._side_opp[1])
        u = U.x.array
        e = self._inner
        out = self.u_material.x.array
        out[:] = u
        out[e] = w * u[e] + (1.0 - w) * u[o] * self._axis[e] / self._axis[o]
        self.u_material.x.scatter_forward()
        return self.u_material

    # ------------------------------------------------------------------------------------------
    def vertex_mean(self, cell_values: np.ndarray) -> np.ndarray:
        """Mean over the cells at every vertex of values on the owned cells (owned vertices)."""
        self._cell.x.array[: self._nq] = cell_values
        self._cell.x.scatter_forward()
        return _assemble_local(self.f_vertex_mean)[: self._np] / self._area_p[: self._np]

    def strains(self, U: fem.Function) -> tuple[np.ndarray, np.ndarray]:
        """Strain measures G (1/s) of the RT velocity ``U`` at owned cells and vertices.

        The strain D for the tensor form, the velocity gradient ∇u for the component form.

        Returns:
            (D_cell, D_vertex), arrays of shape (n, 2, 2).
        """
        self.S.mult(U.x.petsc_vec, self._y)
        self.lift.x.array[: self._nt] = self._y.getArray(readonly=True) / self.area[: self._nt]
        self.lift.x.scatter_forward()
        self.u_k.x.array[:] = U.x.array
        self.strain_c.interpolate(self._strain_expr)
        d_cell = self.strain_c.x.array.reshape(-1, 2, 2)[: self._nq].copy()
        self.S_full.mult(U.x.petsc_vec, self._y)
        d_vert = (self._y.getArray(readonly=True) / self.area[: self._nt]).reshape(-1, 2, 2)
        return d_cell, d_vert.copy()

    def weights(self, g, p, fill) -> np.ndarray:
        """Component weights W (n, 2, 2) (Pa s) of strain measures ``g``: τ_ij = W_ij g_ij.

        Tensor form: W_ij = 2η with η = :meth:`viscosity` of the strain D = ``g``. Component
        form: W_01 = η(|g_01|), W_10 = η(|g_10|), W_00 = W_11 = 0, ``g`` the lab-frame gradient.
        """
        w = np.zeros_like(g)
        if self.form == "tensor":
            w[:] = 2.0 * self.viscosity(g, p, fill)[:, None, None]
        else:
            for i, j in ((0, 1), (1, 0)):
                w[:, i, j] = self._eta(np.abs(g[:, i, j]), p, fill)
        return w

    def viscosity(self, d, p, fill) -> np.ndarray:
        """η = fill · clip(μ p/|γ̇|_reg, η_min, η_max) for strains ``d`` (n, 2, 2) (Pa s)."""
        return self._eta(kinetic.shear_rate(d), p, fill)

    def _eta(self, rate, p, fill) -> np.ndarray:
        """The law: fill · clip(μ p/√(rate² + δ²), η_min, η_max) at shear rates ``rate``."""
        prm = self.prm
        mu = prm["mu_s"]
        if prm["rheology"] == "mu_i":
            i = kinetic.inertial_number(rate, p, prm["diameter"], prm["grain_density"])
            mu = kinetic.mu_of_i(i, prm["mu_s"], prm["dmu"], prm["i0"])
        eta = kinetic.regularised_viscosity(
            mu, p, rate, prm["eta_min"], prm["eta_max"], prm["delta"]
        )
        return np.clip(fill, 0.0, 1.0) * eta

    def update(
        self,
        U: fem.Function,
        p_cell: np.ndarray,
        c_cell: np.ndarray,
        half_cell_weight: np.ndarray,
        mass_dt: np.ndarray,
        p_wall: np.ndarray | None = None,
        p_bed: np.ndarray | None = None,
    ) -> None:
        """Assemble M/Δt + K(η) + W(β) for η, β of the velocity ``U`` (the last iterate).

        Args:
            U: the last iterate (RT function).
            p_cell: friction pressure of the owned cells (Pa).
            c_cell: volume fraction of the owned cells (-).
            half_cell_weight: ρ|g|Δy/2 of the owned cells (Pa), added at bed vertices.
            mass_dt: M/Δt of the owned RT dofs, 0 on walls.
            p_wall: pressure of the owned cells that loads the Coulomb walls (Pa); the
                friction pressure ``p_cell`` if None.
            p_bed: the weight above the owned bed vertices (Pa), or None (the quadrilaterals'
                overburden is in ``p_wall``): the bed is then loaded by cos²θ max(p_w, p_bed)
                (:meth:`femgran.fem.solver.FEMSolver._bed_load`).
        """
        prm = self.prm
        d_cell, d_vert = self.strains(self.material_velocity(U, c_cell))
        fill_c = c_cell / prm["c_star"]
        p_v = self.vertex_mean(p_cell)
        fill_v = self.vertex_mean(fill_c)
        w_c = self.weights(d_cell, p_cell, fill_c)
        w_v = self.weights(d_vert, p_v, fill_v)
        self.weight_c.x.array[: 4 * self._nq] = w_c.ravel()
        self.weight_c.x.scatter_forward()
        # Coulomb walls
        self.Tw.mult(U.x.petsc_vec, self._yp)
        wall_len = self._wall_len[: self._np]
        u_t = np.where(
            self.on_wall,
            self._yp.getArray(readonly=True) / np.where(self.on_wall, wall_len, 1.0),
            0.0,
        )
        p_w = p_v if p_wall is None else self.vertex_mean(p_wall)
        p_w = p_w + np.where(self.bed, self.vertex_mean(half_cell_weight), 0.0)
        if p_bed is not None:  # the larger vertical load, as a normal stress
            p_w = np.where(self.bed, self.bed_cos2 * np.maximum(p_w, p_bed), p_w)
        if prm.get("wall", "coulomb") == "no-slip":
            beta = self._no_slip(u_t, p_w, fill_v)
        else:
            delta_w = prm["delta"] * prm["h"]
            beta = np.where(self.on_wall, prm["mu_wall"] * p_w / np.sqrt(u_t**2 + delta_w**2), 0.0)
        self.beta.x.array[: self._np] = beta
        self.beta.x.scatter_forward()
        # matrices
        self.R.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.R, self.f_cell_wall, bcs=[self.bc])
        self.R.assemble()
        self._w.setArray(w_v.ravel() / self.area[: self._nt])
        self._St.copy(self._St_w, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self._St_w.diagonalScale(R=self._w)
        self._St_w.matMult(self.S, result=self.K)
        A = self.A
        A.zeroEntries()
        A.axpy(1.0, self.R, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        A.axpy(1.0, self.K, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        self._diag.setArray(mass_dt)
        A.setDiagonal(self._diag, addv=PETSc.InsertMode.ADD_VALUES)
        self.last = {
            "eta_cell_max": _allmax(w_c.max(axis=(1, 2)) / _FACTOR[self.form], self.comm),
            "eta_vertex_max": _allmax(w_v.max(axis=(1, 2)) / _FACTOR[self.form], self.comm),
            "beta_max": _allmax(beta, self.comm),
        }

    def _no_slip(self, u_t, p_w, fill_v) -> np.ndarray:
        """β (Pa s/m) of no-slip walls sheared by the bulk law (``boundary.solid_wall``).

        The wall-adjacent velocity u_t sits half a cell, Δn/2 = A_v/|wall at v| (the lumped
        vertex area over the vertex's wall length), from the resting wall: the wall shear rate
        is γ̇_w = |u_t|/(Δn/2) and the traction τ_w = η(γ̇_w) γ̇_w with the bulk's η of
        :meth:`_eta` (μ(I_w), the floor, the vertex fill), loaded by the walls' pressure
        p_w, so β = τ_w/u_t = η(γ̇_w)/(Δn/2) (the module docs' runout table: "bed as the bulk").
        """
        wall = self.on_wall
        length = np.where(wall, self._wall_len[: self._np], 1.0)
        half = self._area_p[: self._np] / length
        eta = self._eta(np.abs(u_t) / half, p_w, fill_v)
        return np.where(wall, eta / half, 0.0)

    def solve(self, rhs_owned: np.ndarray) -> tuple[np.ndarray, int]:
        """Solve the assembled system for the owned RT dofs; returns (U, KSP reason)."""
        self._rhs.setArray(rhs_owned)
        self.ksp.solve(self._rhs, self._sol)
        return self._sol.getArray(readonly=True).copy(), self.ksp.getConvergedReason()

    def energy_matrix(self) -> PETSc.Mat:
        """K(η) + W(β) of the last :meth:`update` (without M/Δt), for tests."""
        out = self.R.copy()
        out.axpy(1.0, self.K, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        return out


#: W = factor · η: 2 in the tensor form (τ = 2ηD), 1 in the component form (τ_01 = η_01 G_01).
_FACTOR = {"tensor": 2.0, "thesis": 1.0}


def _assemble_local(form) -> np.ndarray:
    b = dolfinx.fem.assemble_vector(form)
    b.scatter_reverse(dolfinx.la.InsertMode.add)
    b.scatter_forward()
    return b.array.copy()


def _allmax(a: np.ndarray, comm) -> float:
    return comm.allreduce(float(np.max(a, initial=0.0)), op=MPI.MAX)
