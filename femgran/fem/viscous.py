r"""The frame-indifferent rheology: an implicit viscous step (DESIGN.md §2, §3.1 item 3).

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
sign width δ) and p_w the friction pressure at the wall vertex (the mean of its cells, plus
the weight of the half cell between the cell centres and the bed at the bed).

**η at cells and vertices.** The cell viscosity uses the cell strain sym ∇_h u plus the mean
of L over the cell's vertices; the vertex viscosity uses L_v plus the vertex mean of the cell
strains (one lumped projection of the full distributional strain). Pressure and fill fraction
at a vertex are the means over its cells.
"""

from __future__ import annotations

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.closures import kinetic
from femgran.fem.friction import _drop_small
from femgran.fem.lcp import set_options
from femgran.meshing import TAGS

__all__ = ["ViscousStep", "jump_lifting", "DEFAULT_OPTIONS"]

#: Default options of the viscous solve: the matrix is symmetric positive definite but its
#: viscosity spans η_min .. η_max (1e5 Pa s): a direct solve (PETSc's LU in serial, MUMPS in
#: parallel), as in the prototype.
DEFAULT_OPTIONS: dict[str, object] = {"ksp_type": "preonly", "pc_type": "lu"}


def jump_lifting(u, psi, m):
    """Bilinear form Σ_F ∫_F sym([[u]] ⊗ n):ψ at the facet end points (Q1 tensor × RT).

    Divided by the lumped vertex area it is the vertex shear strain L_v of the module docs.
    """
    n = ufl.FacetNormal(u.ufl_function_space().mesh)
    jump = ufl.sym(ufl.outer(u("-") - u("+"), n("+")))
    return ufl.inner(jump, psi("+")) * m.dS_vertex


def cell_strain(u, psi, m):
    """Bilinear form ∫ sym ∇_h u : ψ with the vertex rule (the cells' normal strains)."""
    return ufl.inner(ufl.sym(ufl.grad(u)), psi) * m.dx_vertex


class ViscousStep:
    """The implicit viscous step of the tensor form on the RTCF1 velocity.

    Args:
        V: the RTCF1 space; bc: its wall condition (zero normal flux).
        m: the measures (:class:`femgran.fem.terms.Measures`).
        facet_tags: the channel's facet tags (:data:`femgran.meshing.TAGS`).
        params: dict with ``mu_s``, ``mu_wall`` (-), ``rheology`` (``coulomb``|``mu_i``),
            ``dmu``, ``i0`` (-), ``diameter`` (m), ``grain_density`` (kg/m³), ``c_star`` (-),
            ``eta_min``, ``eta_max`` (Pa s), ``delta`` (1/s), ``h`` (m), ``dt`` (s).
        prefix, options: PETSc options prefix and options of the solve.
    """

    def __init__(self, V, bc, m, facet_tags, params: dict, prefix: str, options: dict | None):
        self.V, self.bc, self.m = V, bc, m
        self.prm = params
        mesh = V.mesh
        self.comm = mesh.comm
        n = ufl.FacetNormal(mesh)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        T1 = fem.functionspace(mesh, ("Q", 1, (2, 2)))
        T0 = fem.functionspace(mesh, ("DQ", 0, (2, 2)))
        P = fem.functionspace(mesh, ("Q", 1))
        Q = fem.functionspace(mesh, ("DQ", 0))
        self.T1, self.T0, self.P, self.Q = T1, T0, P, Q
        psi = ufl.TestFunction(T1)
        phi = ufl.TestFunction(P)
        # S: the jump lifting (walls: columns of the wall dofs dropped, the normal flux is 0)
        S = dolfinx.fem.petsc.assemble_matrix(fem.form(jump_lifting(u, psi, m)), bcs=[bc])
        S.assemble()
        self.S = _drop_small(S, 1.0e-9 * S.norm(PETSc.NormType.INFINITY))
        Sc = dolfinx.fem.petsc.assemble_matrix(fem.form(cell_strain(u, psi, m)), bcs=[bc])
        Sc.assemble()
        Sc = _drop_small(Sc, 1.0e-9 * Sc.norm(PETSc.NormType.INFINITY))
        self.S_full = Sc.copy()
        self.S_full.axpy(1.0, self.S, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        Sc.destroy()
        self._nt = T1.dofmap.index_map.size_local * T1.dofmap.index_map_bs
        self._np = P.dofmap.index_map.size_local
        self._nq = Q.dofmap.index_map.size_local
        self.area = _assemble_local(fem.form(
            ufl.inner(ufl.as_matrix([[1.0, 1.0], [1.0, 1.0]]), psi) * m.dx_vertex))
        self._area_p = _assemble_local(fem.form(phi * m.dx_vertex))
        # walls: tangential velocity at the wall vertices, u_t = (Tw U)/(∫ψ ds)
        t = ufl.as_vector((-n[1], n[0]))
        self.Tw = dolfinx.fem.petsc.assemble_matrix(
            fem.form(ufl.dot(u, t) * phi * m.ds_vertex), bcs=[bc])
        self.Tw.assemble()
        self._wall_len = _assemble_local(fem.form(phi * m.ds_vertex))
        self.on_wall = self._wall_len[: self._np] > 0
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        bed = fem.locate_dofs_topological(P, tdim - 1, facet_tags.find(TAGS["bottom"]))
        self.bed = np.zeros(self._np, dtype=bool)
        self.bed[bed[bed < self._np]] = True
        # coefficients of the cell and wall terms
        self.eta_c = fem.Function(Q)
        self.beta = fem.Function(P)
        self.lift = fem.Function(T1)  # L_v of the last iterate
        self.u_k = fem.Function(V)
        self.strain_c = fem.Function(T0)
        self._strain_expr = fem.Expression(ufl.sym(ufl.grad(self.u_k)) + self.lift,
                                           T0.element.interpolation_points)
        self._cell = fem.Function(Q)
        self.f_vertex_mean = fem.form(self._cell * phi * m.dx_vertex)
        a = (2.0 * self.eta_c * ufl.inner(ufl.sym(ufl.grad(u)), ufl.sym(ufl.grad(v))) * m.dx
             + self.beta * ufl.dot(u, t) * ufl.dot(v, t) * m.ds_vertex)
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
        solver = "mumps" if self.comm.size > 1 else "petsc"
        opts = {**DEFAULT_OPTIONS, "pc_factor_mat_solver_type": solver, **(options or {})}
        set_options(prefix, opts, ksp.setFromOptions)
        self.ksp = ksp
        self.last = {}  # diagnostics of the last update (η ranges)

    # ------------------------------------------------------------------------------------------
    def vertex_mean(self, cell_values: np.ndarray) -> np.ndarray:
        """Mean over the cells at every vertex of values on the owned cells (owned vertices)."""
        self._cell.x.array[: self._nq] = cell_values
        self._cell.x.scatter_forward()
        return _assemble_local(self.f_vertex_mean)[: self._np] / self._area_p[: self._np]

    def strains(self, U: fem.Function) -> tuple[np.ndarray, np.ndarray]:
        """Strain tensors D (1/s) of the RT velocity ``U`` at owned cells and vertices.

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

    def viscosity(self, d, p, fill) -> np.ndarray:
        """η = fill · clip(μ p/|γ̇|_reg, η_min, η_max) for strains ``d`` (n, 2, 2) (Pa s)."""
        prm = self.prm
        rate = kinetic.shear_rate(d)
        mu = prm["mu_s"]
        if prm["rheology"] == "mu_i":
            i = kinetic.inertial_number(rate, p, prm["diameter"], prm["grain_density"])
            mu = kinetic.mu_of_i(i, prm["mu_s"], prm["dmu"], prm["i0"])
        eta = kinetic.regularised_viscosity(mu, p, rate, prm["eta_min"], prm["eta_max"],
                                            prm["delta"])
        return np.clip(fill, 0.0, 1.0) * eta

    def update(self, U: fem.Function, p_cell: np.ndarray, c_cell: np.ndarray,
               half_cell_weight: np.ndarray, mass_dt: np.ndarray) -> None:
        """Assemble M/Δt + K(η) + W(β) for η, β of the velocity ``U`` (the last iterate).

        Args:
            U: the last iterate (RT function).
            p_cell: friction pressure of the owned cells (Pa).
            c_cell: volume fraction of the owned cells (-).
            half_cell_weight: ρ|g|Δy/2 of the owned cells (Pa), added at bed vertices.
            mass_dt: M/Δt of the owned RT dofs, 0 on walls.
        """
        prm = self.prm
        d_cell, d_vert = self.strains(U)
        fill_c = c_cell / prm["c_star"]
        p_v = self.vertex_mean(p_cell)
        fill_v = self.vertex_mean(fill_c)
        eta_c = self.viscosity(d_cell, p_cell, fill_c)
        eta_v = self.viscosity(d_vert, p_v, fill_v)
        self.eta_c.x.array[: self._nq] = eta_c
        self.eta_c.x.scatter_forward()
        # Coulomb walls
        self.Tw.mult(U.x.petsc_vec, self._yp)
        wall_len = self._wall_len[: self._np]
        u_t = np.where(self.on_wall, self._yp.getArray(readonly=True)
                       / np.where(self.on_wall, wall_len, 1.0), 0.0)
        p_w = p_v + np.where(self.bed, self.vertex_mean(half_cell_weight), 0.0)
        delta_w = prm["delta"] * prm["h"]
        beta = np.where(self.on_wall, prm["mu_wall"] * p_w / np.sqrt(u_t**2 + delta_w**2), 0.0)
        self.beta.x.array[: self._np] = beta
        self.beta.x.scatter_forward()
        # matrices
        self.R.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.R, self.f_cell_wall, bcs=[self.bc])
        self.R.assemble()
        w = np.repeat(2.0 * eta_v, 4) / self.area[: self._nt]
        self._w.setArray(w)
        self._St.copy(self._St_w, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self._St_w.diagonalScale(R=self._w)
        self._St_w.matMult(self.S, result=self.K)
        A = self.A
        A.zeroEntries()
        A.axpy(1.0, self.R, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        A.axpy(1.0, self.K, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        self._diag.setArray(mass_dt)
        A.setDiagonal(self._diag, addv=PETSc.InsertMode.ADD_VALUES)
        self.last = {"eta_cell_max": _allmax(eta_c, self.comm),
                     "eta_vertex_max": _allmax(eta_v, self.comm),
                     "beta_max": _allmax(beta, self.comm)}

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


def _assemble_local(form) -> np.ndarray:
    b = dolfinx.fem.assemble_vector(form)
    b.scatter_reverse(dolfinx.la.InsertMode.add)
    b.scatter_forward()
    return b.array.copy()


def _allmax(a: np.ndarray, comm) -> float:
    return comm.allreduce(float(np.max(a, initial=0.0)), op=MPI.MAX)
