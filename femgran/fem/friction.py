r"""Coulomb shear as bounded impulses between neighbouring velocity dofs (DESIGN.md §3.1.2).

The thesis's component form (2.20 / 2.27): |τ_ij| <= p tan φ on the off-diagonal components
only, with τ_xy acting between vertically neighbouring facets of the horizontal velocity and
τ_yx between horizontally neighbouring facets of the vertical velocity, and wall friction
tan φ_w between a wall and the facets beside it. As in :mod:`femgran.fv.solver`, each such
pair is a *link* with an impulse λ, bounded by |λ| <= Λ = Δt tan φ p_link A (A the length of
the link's interface), and the impulses solve the box-constrained QP

    min ½ λᵀ C M⁻¹ Cᵀ λ + λᵀ C U*   subject to  −Λ <= λ <= Λ,

whose optimality conditions say: a link whose relative velocity can be stopped by an impulse
below its bound sticks (static zones are held exactly), the others slide with the bounded
impulse, which never reverses their relative motion. The QP is solved as a bounded linear VI
on PETSc SNES ``vinewtonrsls`` (:class:`femgran.fem.lcp.BoundedVI`).

On the RTCF1 mesh of rectangles the links sit at the mesh vertices: at a vertex, the
x-component of a Q1 vector is the link between the vertical facets above and below it (the
horizontal velocity's τ_xy; at the bed and the lid, between the facet and the wall), the
y-component the link between the horizontal facets left and right of it. The link-velocity
operator C (Q1 vector × RT) is assembled once from a vertex-quadrature facet integral of the
tangential jump, "upper/right minus lower/left" (:func:`link_jump`).

The link load p_link is the friction pressure (the packing pressure, or the weight of the grains
above where larger: see :class:`Overburden`) averaged over the cells at the vertex (the lumped
Q1 projection); a bed link sits half a cell below its cells' centres and also carries that
half cell's weight.
"""

from __future__ import annotations

import math

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.fem.lcp import PARALLEL_CHAINS, BoundedVI, VIResult
from femgran.meshing import TAGS

__all__ = ["LinkFriction", "Overburden", "SHIFT", "link_jump", "link_length"]

#: Relative diagonal shift of C M⁻¹ Cᵀ (see :meth:`LinkFriction.set_masses`). The FV scheme
#: uses 1e-12 with its exact tridiagonal solver; with sparse direct solves on PETSc that makes
#: SNES VI cycle (femgran.fem.lcp), 1e-9 does not. It changes relative velocities by about
#: SHIFT × the impulse's velocity (< 1e-10 m/s); measured rest speed of a layer on a 20° bed:
#: 1.7e-9 m/s (1e-6: creep at 4e-6 m/s).
SHIFT = 1.0e-9


def _tangent_sign(n, frame=None):
    """Tangent of a facet, its channel-frame tangent and the sign that orders its two sides.

    The sign orders the sides lower/left → upper/right of the channel. ``frame`` is R of
    ``geometry.rotation`` (lab = R · channel; None: the unrotated channel): the links are those
    of the channel's own grid, so their components (ψ·Rᵀt) and sides follow the mesh.
    """
    t = ufl.as_vector((-n[1], n[0]))
    if frame is None:
        return t, t, n[0] + n[1]  # axis-aligned facets: n = ±e_x or ±e_y
    rt = ufl.as_matrix(np.asarray(frame, dtype=float).T.tolist())
    nc = ufl.dot(rt, n)
    return t, ufl.dot(rt, t), nc[0] + nc[1]


def link_jump(u, psi, m, frame=None):
    """Bilinear form of Σ_links (upper/right − lower/left tangential velocity) ψ · |e|/2.

    Interior facets at their end points (``dS_vertex``): the tangential component of u on each
    side picks the facet of that side's cell through the vertex; exterior facets: the wall
    side is at rest. ``frame``: see :func:`_tangent_sign`.
    """
    n = ufl.FacetNormal(u.ufl_function_space().mesh)
    t, tc, s = _tangent_sign(n("+"), frame)
    interior = s * ufl.dot(u("-") - u("+"), t) * ufl.dot(psi("+"), tc) * m.dS_vertex
    te, tce, se = _tangent_sign(n, frame)
    exterior = -se * ufl.dot(u, te) * ufl.dot(psi, tce) * m.ds_vertex
    return interior + exterior


def link_length(psi, m, frame=None):
    """Linear form of the interface length of every link, Σ |e|/2 over its facets (m)."""
    n = ufl.FacetNormal(psi.ufl_function_space().mesh)
    _, t, _ = _tangent_sign(n("+"), frame)
    _, te, _ = _tangent_sign(n, frame)
    # (ψ·t)² at the vertices, written linearly in ψ: the Q1 basis is one at its own vertex
    return (ufl.dot(psi("+"), ufl.as_vector((t[0] ** 2, t[1] ** 2))) * m.dS_vertex
            + ufl.dot(psi, ufl.as_vector((te[0] ** 2, te[1] ** 2))) * m.ds_vertex)


class Overburden:
    """Weight of the grains above each cell centre (Pa) on the structured channel.

    Args:
        column, row: column and row index of every owned cell.
        shape: (nx, ny) of the structured mesh.
        dy: row height (m).
        comm: communicator of the mesh.
    """

    def __init__(self, column, row, shape, dy, comm: MPI.Comm):
        self.column, self.row, self.shape, self.dy, self.comm = column, row, shape, dy, comm

    def __call__(self, rho_g: np.ndarray) -> np.ndarray:
        """Overburden at the owned cells for the weight density ρ|g| (N/m³) of those cells."""
        w = np.zeros(self.shape)
        np.add.at(w, (self.column, self.row), rho_g * self.dy)
        total = np.empty_like(w)
        self.comm.Allreduce(w, total, op=MPI.SUM)
        above = np.cumsum(total[:, ::-1], axis=1)[:, ::-1] - 0.5 * total
        return above[self.column, self.row]


class LinkFriction:
    """The friction projection of one time step on the RTCF1 velocity.

    Args:
        space: the Q1 vector space of the links.
        V: the RTCF1 space; bc: its wall condition (zero normal flux).
        m: the measures (:class:`femgran.fem.terms.Measures`).
        facet_tags: the channel's facet tags (:data:`femgran.meshing.TAGS`).
        tan_phi, tan_phi_wall: internal and wall friction coefficients.
        prefix, options, tol: PETSc options prefix and options of the VI, accepted natural
            residual (m/s).
        frame: R of ``geometry.rotation`` (None: unrotated). The links are those of the
            channel's grid (the component ψ·Rᵀt), so the projection follows the mesh and a
            rotated channel gives the unrotated answer by construction.
    """

    def __init__(self, space, V, bc, m, facet_tags, tan_phi: float, tan_phi_wall: float,
                 prefix: str, options: dict | None, tol: float, frame=None):
        self.space = space
        mesh = space.mesh
        psi = ufl.TestFunction(space)
        u = ufl.TrialFunction(V)
        self.C = dolfinx.fem.petsc.assemble_matrix(fem.form(link_jump(u, psi, m, frame)),
                                                   bcs=[bc])
        self.C.assemble()
        length = dolfinx.fem.petsc.assemble_vector(fem.form(link_length(psi, m, frame)))
        length.ghostUpdate(PETSc.InsertMode.ADD_VALUES, PETSc.ScatterMode.REVERSE)
        self.length = length.getArray(readonly=True).copy()  # owned, per link (m)
        inv = self.C.createVecLeft()
        inv.setArray(1.0 / self.length)
        self.C.diagonalScale(L=inv)  # rows: relative velocities (m/s)
        # entries are ±1/|f| and 0; keep only those: the round-off of slightly tilted facets
        # (1e-13 relative) would give the links along walls tiny, near-singular rows, and the
        # facet-integral pattern (every dof of the cells at a vertex) would make C M⁻¹ Cᵀ dense
        self.C = _drop_small(self.C, 1.0e-9 * self.C.norm(PETSc.NormType.INFINITY))
        self._scaled = self.C.copy()
        self._minv = self.C.createVecRight()
        # C M⁻¹ Cᵀ as (C M⁻¹) Cᵀ with Cᵀ explicit: MatMatTransposeMult cannot reuse in parallel
        self._Ct = self.C.transpose(PETSc.Mat())
        self._product = self._scaled.matMult(self._Ct)
        # the operator of the VI: the product plus a diagonal present in every row (links
        # without an inner dof have empty rows in the product)
        self.A = self._product.duplicate(copy=True)
        self.A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        zero = self.A.createVecLeft()
        self.A.setDiagonal(zero, addv=PETSc.InsertMode.ADD_VALUES)
        self.A.assemble()
        zero.destroy()
        self.vi = BoundedVI(self.A, prefix, options, tol=tol, parallel=PARALLEL_CHAINS,
                            natural_stop=True)
        self._b = self.C.createVecLeft()
        self._lam = self.C.createVecLeft()
        self._impulse = self.C.createVecRight()
        bs = space.dofmap.index_map_bs
        n_owned = space.dofmap.index_map.size_local * bs
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        walls = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        on_wall = np.zeros(n_owned, dtype=bool)
        blocks = fem.locate_dofs_topological(space, tdim - 1, walls)
        for comp in range(bs):
            dofs = blocks * bs + comp
            on_wall[dofs[dofs < n_owned]] = True
        self.tan = np.where(on_wall, tan_phi_wall, tan_phi)
        # bed links (x-component at bed vertices) also carry the half cell below the centres
        bed = fem.locate_dofs_topological(space, tdim - 1, facet_tags.find(TAGS["bottom"]))
        self.bed = np.zeros(n_owned, dtype=bool)
        dofs = bed * bs
        self.bed[dofs[dofs < n_owned]] = True
        # lumped Q1 projection: the mean over the cells at each vertex
        self._load = fem.Function(fem.functionspace(mesh, ("DQ", 0, (2,))))
        self.f_project = fem.form(ufl.inner(self._load, psi) * m.dx_vertex)
        lumped = dolfinx.fem.petsc.assemble_vector(
            fem.form(ufl.inner(ufl.as_vector((1.0, 1.0)), psi) * m.dx_vertex))
        lumped.ghostUpdate(PETSc.InsertMode.ADD_VALUES, PETSc.ScatterMode.REVERSE)
        self._lumped = lumped.getArray(readonly=True).copy()
        self._nq = self._load.function_space.dofmap.index_map.size_local
        self.active = np.zeros(n_owned, dtype=bool)

    def vertex_mean(self, cell_values: np.ndarray) -> np.ndarray:
        """Mean over the cells at every vertex of values on the owned cells, per link."""
        arr = self._load.x.array.reshape(-1, 2)
        arr[: self._nq, 0] = cell_values
        arr[: self._nq, 1] = cell_values
        self._load.x.scatter_forward()
        vec = dolfinx.fem.petsc.assemble_vector(self.f_project)
        vec.ghostUpdate(PETSc.InsertMode.ADD_VALUES, PETSc.ScatterMode.REVERSE)
        out = vec.getArray(readonly=True) / self._lumped
        vec.destroy()
        return out

    def link_load(self, p_fric: np.ndarray, half_cell_weight: np.ndarray) -> np.ndarray:
        """Friction pressure of every owned link (Pa).

        Inner links sit on a cell corner: the mean of their four cells. A bed link sits half a
        cell below its two cells' centres: their mean plus the weight of that half cell.

        Args:
            p_fric: friction pressure of the owned cells (Pa).
            half_cell_weight: ρ|g|Δy/2 of the owned cells (Pa).
        """
        load = self.vertex_mean(p_fric)
        load[self.bed] += self.vertex_mean(half_cell_weight)[self.bed]
        return load

    def set_masses(self, minv_owned: np.ndarray) -> None:
        """Build C M⁻¹ Cᵀ for this step's facet masses (M⁻¹ in dof units, 0 on walls)."""
        self._minv.setArray(minv_owned)
        self.C.copy(self._scaled, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self._scaled.diagonalScale(R=self._minv)
        self._scaled.matMult(self._Ct, result=self._product)
        self.A.zeroEntries()
        self.A.axpy(1.0, self._product, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        diag = self.A.getDiagonal()
        self.active = diag.getArray(readonly=True) > 0.0
        # a chain held by walls at both ends has one more link than dofs: C M⁻¹ Cᵀ is singular
        # there (a uniform inner impulse moves nothing); a relative shift (:data:`SHIFT`) picks the
        # smallest such impulse and leaves the velocities unchanged (as the FV scheme)
        diag.scale(SHIFT)
        self.A.setDiagonal(diag, addv=PETSc.InsertMode.ADD_VALUES)
        diag.destroy()

    def transpose(self, lam: np.ndarray) -> np.ndarray:
        """Cᵀλ of owned link impulses on the owned RT dofs (the velocity change is M⁻¹ Cᵀλ)."""
        self._lam.setArray(lam)
        self.C.multTranspose(self._lam, self._impulse)
        return self._impulse.getArray(readonly=True).copy()

    def project(self, U: PETSc.Vec, p_link: np.ndarray, dt: float, lam: np.ndarray | None
                ) -> tuple[np.ndarray, VIResult]:
        """Add the friction impulses to the owned velocities of ``U`` (in place).

        Args:
            U: the RT velocity (owned values are read and overwritten).
            p_link: friction pressure of every owned link (Pa).
            dt: the time step (s).
            lam: the impulses of the last solve (warm start) or None.

        Returns:
            The impulses and the VI result.
        """
        bound = np.where(self.active, dt * self.tan * p_link * self.length, 0.0)
        self.C.mult(U, self._b)
        # links without an inner dof (at corners, along walls) have empty rows: F = 1 > 0 at
        # their bound λ = 0 keeps them out of SNES VI's reduced (inactive) set
        self.vi.q.setArray(np.where(self.active, self._b.getArray(readonly=True), 1.0))
        x = np.zeros_like(bound) if lam is None else lam.copy()
        res = self.vi.solve(x, -bound, bound)
        self._lam.setArray(x)
        self.C.multTranspose(self._lam, self._impulse)
        self._impulse.pointwiseMult(self._impulse, self._minv)
        U.axpy(1.0, self._impulse)
        return x, res


def _drop_small(mat: PETSc.Mat, tol: float) -> PETSc.Mat:
    """A copy of an AIJ matrix without the entries of magnitude below ``tol`` in its pattern."""
    ia, ja, a = mat.getValuesCSR()
    keep = np.abs(a) > tol
    counts = np.add.reduceat(keep.astype(np.int32), ia[:-1]) if a.size else np.zeros(0)
    counts = np.where(np.diff(ia) > 0, counts, 0)
    ia_new = np.concatenate([[0], np.cumsum(counts)]).astype(ia.dtype)
    out = PETSc.Mat().createAIJ(mat.getSizes(), csr=(ia_new, ja[keep], a[keep]),
                                comm=mat.getComm())
    out.assemble()
    mat.destroy()
    return out


def wall_friction(scene) -> tuple[float, float]:
    """(tan φ, tan φ_w) of a scene: zero without friction, zero at free-slip walls."""
    sp = scene.species[0]
    if not scene.physics.friction:
        return 0.0, 0.0
    phi_w = scene.boundary.wall_friction_angle
    phi_w = sp.friction_angle if phi_w is None else phi_w
    tan_w = 0.0 if scene.boundary.solid_wall == "free-slip" else math.tan(math.radians(phi_w))
    return math.tan(math.radians(sp.friction_angle)), tan_w
