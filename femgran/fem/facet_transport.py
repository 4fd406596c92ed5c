r"""The momentum predictor's transport operators from facet arrays, without UFL assembly.

The momentum transport of the staggered control volumes on RTCF1 over rectangles is the UFL
form :func:`femgran.fem.fluid.fluid_transport` (Patankar's hybrid coefficients; with μ = 0 the
upwind :func:`femgran.fem.terms.momentum_transport` of the dry solids, with the collisional
μ_c the solids' :meth:`femgran.fem.collisions.CollisionalStress.transport`). Every one of its
terms is a per-step coefficient at a quadrature point times a product of basis-function values
that depends on the mesh only:

- the cell term at the four facet-midpoint points q of a cell K,
  a_q · 4 (r·∇φ_j r)(φ_i·r)/|r|⁴ · |det J_q|/4 with a_q = max(f_in, μ_K/2 + f_in/2, 0),
  f_in = G_K·r and r = x_q − x_K;
- the vertex term at the two end points P of an interior facet e,
  ±a_± |e|/2 (φ_j·t)(φ_i·t) on the tangential traces of the two cells, with
  a_± = max(∓g_P·n, d_P ∓ g_P·n/2, 0) and d_P = μ_P/(½(|K⁺| + |K⁻|) |𝟙·n|);
- for no-slip walls the wall term at the end points of a wall facet,
  wall · μ_P/(|K| |𝟙·n|) |e|/2 (φ_j·t)(φ_i·t).

:class:`FacetTransport` evaluates the mesh-only products once, from the basis of the space
mapped as DOLFINx maps it (contravariant Piola on the bilinear cell map, the dof sign
transformations, the facet normals of the Jacobian at the point), so that the cells of the
gmsh channel, rectangles only to ~1e-12 (their facets are tilted by round-off of the node
coordinates), give the form's own couplings; products below 1e-15 of the largest one of their
point are left out (zero on exact rectangles: only the facet's own dof and its opposite or
collinear neighbour then couple). Per step it computes the coefficients a_q, a_±, d_P from the
arrays of the form's coefficients, multiplies and writes the operator with one
:meth:`petsc4py.PETSc.Mat.setValuesCOO` into the matrix, whose COO pattern is set once
(:meth:`FacetTransport.attach`). The Dirichlet treatment is the one of
``assemble_matrix(A, form, bcs=[bc])``: rows and columns of the wall dofs zero, 1 on their
diagonal. Each contribution is assembled once, on the rank owning its cell or facet (as
DOLFINx does); rows of ghost dofs go to their owners through PETSc's COO.

The UFL forms stay the definition (``ENABLED = False`` assembles them instead):
``tests/fem/test_facet_transport.py`` checks that both agree to round-off, serially and on 2
ranks, for the dry solids, with collisions and for the fluid with no-slip and free-slip walls.

Measured (thesis grid of set 1, 17 640 cells, serial, a second job on each core): an operator
5–6 ms an assembly (1.4 M products summed into 313 k entries by a sparse map, one
``setValuesCOO``) against 85 (dry) to 95 ms (with μ) for the UFL form; building one 1 s. The
coupled predictor of set 1 in k–ε air 125 against 347 ms per step over 30 steps, the kinetic
energies and corner pressure after them the same to 13 digits.
"""

from __future__ import annotations

import basix
import dolfinx.fem.petsc
import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc

__all__ = ["ENABLED", "FacetTransport", "assemble_transport"]

#: the solvers assemble their transport operators from facet arrays on quadrilaterals; False:
#: from the UFL forms (read when a solver is built; the tests' reference path)
ENABLED = True

#: products of basis values below this fraction of the largest of their quadrature point are
#: left out of the pattern (exactly zero on rectangles; round-off of the node coordinates else)
DROP = 1.0e-15

# the bilinear map of the reference square, vertices (0,0), (1,0), (0,1), (1,1) (DOLFINx order)
_REF = basix.geometry(basix.CellType.quadrilateral)
_FACETS = np.array(basix.topology(basix.CellType.quadrilateral)[1])  # facet j: its 2 vertices
_NORMALS = np.array(basix.cell.facet_outward_normals(basix.CellType.quadrilateral))
#: the facet-midpoint points of ``Measures.dx_midpoints``, point q on facet q
_MIDPOINTS = np.array([[0.5, 0.0], [0.0, 0.5], [1.0, 0.5], [0.5, 1.0]])


def _einsum(subscripts: str, *operands) -> np.ndarray:
    """:func:`numpy.einsum` with its contraction order optimised (several times faster here)."""
    return np.einsum(subscripts, *operands, optimize=True)


def _q1(xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Q1 shape functions (4,) and their reference gradients (4, 2) at the point ``xi``."""
    x, y = xi
    n = np.array([(1 - x) * (1 - y), x * (1 - y), (1 - x) * y, x * y])
    dn = np.array([[-(1 - y), -(1 - x)], [1 - y, -x], [-y, 1 - x], [y, x]])
    return n, dn


class _Basis:
    """The physical RTCF1 basis of a set of cells at reference points, as DOLFINx maps it."""

    def __init__(self, V, coords: np.ndarray, signs: np.ndarray):
        self.element = V.ufl_element().basix_element
        self.X = coords  # (cells, 4, 2) vertex coordinates
        self.signs = signs  # (cells, 4) dof transformations (±1)

    def at(self, cells: np.ndarray, xi: np.ndarray, grad: bool = False):
        """Values (n, 4 dofs, 2) [and gradients (n, 4, 2, 2), ∂φ_i/∂x_l], x (n, 2), J (n, 2, 2).

        φ_j = s_j J ψ_j / det J (contravariant Piola on the bilinear map); its gradient includes
        the derivative of J/det J (the map is not affine on a perturbed rectangle).
        """
        X = self.X[cells]
        n, dn = _q1(xi)
        x = _einsum("a,cai->ci", n, X)
        J = _einsum("cai,ak->cik", X, dn)  # J_ik = ∂x_i/∂ξ_k
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        tab = self.element.tabulate(1 if grad else 0, xi[None, :])  # (nd, 1, dofs, 2)
        psi = tab[0, 0]
        s = self.signs[cells]
        phi = s[:, :, None] * _einsum("cik,jk->cji", J, psi) / det[:, None, None]
        if not grad:
            return phi, x, J
        # ∂J/∂ξ_k: only the mixed second derivative of the bilinear map, D = X0 − X1 − X2 + X3
        D = X[:, 0] - X[:, 1] - X[:, 2] + X[:, 3]
        dJ = np.zeros(J.shape + (2,))  # [c, i, m, k] = ∂J_im/∂ξ_k
        dJ[:, :, 1, 0] = D
        dJ[:, :, 0, 1] = D
        adj = np.stack(
            [np.stack([J[:, 1, 1], -J[:, 0, 1]], -1), np.stack([-J[:, 1, 0], J[:, 0, 0]], -1)], 1
        )  # adj(J) = det J⁻¹
        ddet = _einsum("cmi,cimk->ck", adj, dJ)  # ∂det/∂ξ_k = tr(adj J ∂_k J)
        dpsi = np.stack([tab[1, 0], tab[2, 0]], -1)  # [j, m, k] = ∂ψ_jm/∂ξ_k
        dphi_ref = (_einsum("cimk,jm->cjik", dJ, psi) + _einsum("cim,jmk->cjik", J, dpsi)) / det[
            :, None, None, None
        ]
        dphi_ref -= (
            _einsum("cim,jm->cji", J, psi)[..., None] * (ddet / (det**2)[:, None])[:, None, None, :]
        )
        dphi_ref *= s[:, :, None, None]
        jinv = adj / det[:, None, None]
        dphi = _einsum("cjik,ckl->cjil", dphi_ref, jinv)
        return phi, x, J, dphi, det


def _at_vertices(basis: _Basis, cells: np.ndarray, vertex: np.ndarray):
    """Basis values (n, 4, 2) and J (n, 2, 2) of ``cells`` at their reference vertex ``vertex``."""
    phi = np.empty((cells.size, 4, 2))
    J = np.empty((cells.size, 2, 2))
    for v in range(4):
        sel = vertex == v
        if np.any(sel):
            phi[sel], _, J[sel] = basis.at(cells[sel], _REF[v])
    return phi, J


def _normal(J: np.ndarray, facet: np.ndarray) -> np.ndarray:
    """Unit outward normals J⁻ᵀ n̂ / |J⁻ᵀ n̂| of the reference facets ``facet`` (n, 2)."""
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    nr = _NORMALS[facet]
    # J⁻ᵀ = adj(J)ᵀ / det
    v = (
        np.stack(
            [
                J[:, 1, 1] * nr[:, 0] - J[:, 1, 0] * nr[:, 1],
                -J[:, 0, 1] * nr[:, 0] + J[:, 0, 0] * nr[:, 1],
            ],
            -1,
        )
        / det[:, None]
    )
    return v / np.linalg.norm(v, axis=1)[:, None]


def _facet_size(J: np.ndarray, facet: np.ndarray) -> np.ndarray:
    """|J t̂| of the reference facets ``facet``: their length on the (straight) physical facet."""
    t = _REF[_FACETS[facet, 1]] - _REF[_FACETS[facet, 0]]
    return np.linalg.norm(_einsum("cik,ck->ci", J, t), axis=1)


class FacetTransport:
    """Algebraic assembly of :func:`femgran.fem.fluid.fluid_transport` (see the module docs).

    Args:
        solver: the FEM solver on the structured quadrilateral channel (its geometry built:
            ``inner``, ``x_centre``, ``vol``).
        g_centre: the mass flux at the cell centres (DQ0 vector Function, kg/m²/s).
        g_vertex: its lumped Q1 projection (Q1 vector Function).
        viscosity: the cell and vertex viscosity (a
            :class:`femgran.fem.fluid.StaggeredViscosity`: ``cell``, ``vertex``), or None for
            μ = 0 (:func:`femgran.fem.terms.momentum_transport`).
        wall: the conductance factor of the wall term (2 no-slip, 0 none).
    """

    def __init__(self, solver, g_centre, g_vertex, viscosity=None, wall: float = 0.0):
        s = solver
        msh, V = s.mesh, s.V
        self.g_centre, self.g_vertex = g_centre, g_vertex
        self.viscosity, self.wall = viscosity, float(wall)
        if self.wall > 0.0 and viscosity is None:
            raise ValueError("FacetTransport: a wall term needs a viscosity")
        top = msh.topology
        top.create_connectivity(2, 1)
        top.create_connectivity(1, 2)
        top.create_entity_permutations()
        n_cells = top.index_map(2).size_local + top.index_map(2).num_ghosts
        n_own = top.index_map(2).size_local
        geo = msh.geometry
        if geo.dofmaps[0].shape[1] != 4:
            raise ValueError("FacetTransport: needs the bilinear quadrilateral geometry")
        X = geo.x[geo.dofmaps[0]][:, :, :2]
        nodes = geo.dofmaps[0]  # the vertices' node numbers: match the points of two cells
        dofs = V.dofmap.list  # (cells, 4): dof j on reference facet j
        signs = np.empty((n_cells, 4))
        info = top.get_cell_permutation_info()
        for c in range(n_cells):
            row = np.ones(4)
            V.element.T_apply(row, info[c : c + 1], 1)
            signs[c] = row
        basis = _Basis(V, X, signs)
        imap = V.dofmap.index_map
        glob = imap.local_to_global(np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32))
        wall_dof = s.inner <= 0.0
        # coefficient locations: DQ0 vector blocks, DQ0 dofs, Q1 vector blocks, Q1 dofs
        self._w_block = g_centre.function_space.dofmap.list[:, 0]
        self._q_dof = s.Q.dofmap.list[:, 0]
        self._p_block = g_vertex.function_space.dofmap.list  # (cells, 4 vertices)
        self._m_dof = viscosity.vertex.function_space.dofmap.list if viscosity is not None else None
        vol = s.vol.x.array[self._q_dof]
        xc = s.x_centre.x.array.reshape(-1, 2)[s.x_centre.function_space.dofmap.list[:, 0]]
        rows, cols, facs, coef = [], [], [], []  # coef: index into the per-step coefficients

        def add(r_dofs, c_dofs, fac, idx):
            """Contributions fac (n, nr, nc) of rows r_dofs (n, nr) × cols c_dofs (n, nc)."""
            n, nr, nc = fac.shape
            big = np.max(np.abs(fac).reshape(n, -1), axis=1, initial=0.0)
            keep = np.abs(fac) > DROP * big[:, None, None]
            rr = np.broadcast_to(r_dofs[:, :, None], fac.shape)[keep]
            cc = np.broadcast_to(c_dofs[:, None, :], fac.shape)[keep]
            ii = np.broadcast_to(idx[:, None, None], fac.shape)[keep]
            rows.append(rr)
            cols.append(cc)
            facs.append(fac[keep])
            coef.append(ii)

        # (1) cell term at the facet-midpoint points of the owned cells
        own = np.arange(n_own)
        self._cells = own
        self._r = np.empty((n_own, 4, 2))
        offset = 0
        for q, xi in enumerate(_MIDPOINTS):
            phi, x, J, dphi, det = basis.at(own, xi, grad=True)
            r = x - xc[own]
            self._r[:, q] = r
            rr = _einsum("ci,ci->c", r, r)
            vr = _einsum("cji,ci->cj", phi, r)  # φ_i·r (test)
            rgr = _einsum("cjil,cl->cji", dphi, r)
            rgr = _einsum("ci,cji->cj", r, rgr)  # r·∇φ_j r (trial)
            w = 0.25 * np.abs(det)
            fac = 4.0 * vr[:, :, None] * rgr[:, None, :] / (rr**2)[:, None, None] * w[:, None, None]
            add(dofs[own], dofs[own], fac, offset + 4 * own + q)
        offset += 4 * n_own
        # the cells' facets, their facet indices and the reference facets
        c2f = top.connectivity(2, 1).array.reshape(-1, 4)
        f2c = top.connectivity(1, 2)
        n_facets = top.index_map(1).size_local
        counts = np.diff(f2c.offsets)[:n_facets]
        starts = f2c.offsets[:n_facets]
        interior = np.flatnonzero(counts == 2)
        exterior = np.flatnonzero(counts == 1)
        # (2) vertex term at the end points of the owned interior facets
        kp = f2c.array[starts[interior]]
        km = f2c.array[starts[interior] + 1]
        jp = np.argmax(c2f[kp] == interior[:, None], axis=1)
        nf = interior.size
        self._vert_cells = (kp, km)
        self._vert_local = np.empty((nf, 2, 2), dtype=np.int64)  # [facet, point, side]
        self._vert_n = np.empty((nf, 2, 2))
        self._vert_d = np.empty((nf, 2))
        for p in range(2):
            ap = _FACETS[jp, p]  # the end point: a reference vertex of K+
            node = nodes[kp, ap]
            am = np.argmax(nodes[km] == node[:, None], axis=1)
            if not np.all(nodes[km, am] == node):
                raise RuntimeError("FacetTransport: the two cells of a facet share no vertex")
            self._vert_local[:, p, 0], self._vert_local[:, p, 1] = ap, am
            (phi_p, J_p), (phi_m, _) = _at_vertices(basis, kp, ap), _at_vertices(basis, km, am)
            n_plus = _normal(J_p, jp)
            self._vert_n[:, p] = n_plus
            t = np.stack([-n_plus[:, 1], n_plus[:, 0]], -1)
            bp = _einsum("cji,ci->cj", phi_p, t)
            bm = _einsum("cji,ci->cj", phi_m, t)
            ones_n = np.abs(_einsum("cji,ci->c", phi_p, n_plus))
            self._vert_d[:, p] = 1.0 / (0.5 * (vol[kp] + vol[km]) * ones_n)
            w = 0.5 * _facet_size(J_p, jp)
            c = np.concatenate([bp, -bm], axis=1)  # the trial's tangential jump
            both = np.concatenate([dofs[kp], dofs[km]], axis=1)
            add(
                dofs[kp],
                both,
                w[:, None, None] * bp[:, :, None] * c[:, None, :],
                offset + 2 * (2 * np.arange(nf) + p),
            )
            add(
                dofs[km],
                both,
                -w[:, None, None] * bm[:, :, None] * c[:, None, :],
                offset + 2 * (2 * np.arange(nf) + p) + 1,
            )
        offset += 4 * nf
        # (3) wall term at the end points of the owned exterior facets (no-slip walls)
        self._wall_cells = np.empty(0, dtype=np.int64)
        if self.wall > 0.0:
            kw = f2c.array[starts[exterior]]
            jw = np.argmax(c2f[kw] == exterior[:, None], axis=1)
            nw = exterior.size
            self._wall_cells = kw
            self._wall_local = np.empty((nw, 2), dtype=np.int64)
            self._wall_d = np.empty((nw, 2))
            for p in range(2):
                a = _FACETS[jw, p]
                self._wall_local[:, p] = a
                phi, J = _at_vertices(basis, kw, a)
                nrm = _normal(J, jw)
                te = np.stack([-nrm[:, 1], nrm[:, 0]], -1)
                b = _einsum("cji,ci->cj", phi, te)
                ones_n = np.abs(_einsum("cji,ci->c", phi, nrm))
                w = 0.5 * _facet_size(J, jw)
                self._wall_d[:, p] = w / (vol[kw] * ones_n)
                add(
                    dofs[kw],
                    dofs[kw],
                    b[:, :, None] * b[:, None, :],
                    offset + 2 * np.arange(nw) + p,
                )
            offset += 2 * nw
        # rows and columns of the wall dofs are zero, 1 on the diagonal of the owned ones
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        keep = ~(wall_dof[rows] | wall_dof[cols])
        walls = np.flatnonzero(wall_dof[: imap.size_local])
        self._n_coef = offset + 1
        factor = np.concatenate([np.concatenate(facs)[keep], np.ones(walls.size)])
        coef = np.concatenate([np.concatenate(coef)[keep], np.full(walls.size, offset)])
        rows = np.concatenate([rows[keep], walls])
        cols = np.concatenate([cols[keep], walls])
        # one COO entry per matrix position; the values are a sparse map of the coefficients
        n_local = glob.size
        pos, entry = np.unique(rows.astype(np.int64) * n_local + cols, return_inverse=True)
        self._rows = glob[pos // n_local].astype(PETSc.IntType)
        self._cols = glob[pos % n_local].astype(PETSc.IntType)
        self._map = sp.csr_matrix((factor, (entry.ravel(), coef)), shape=(pos.size, offset + 1))
        self._a = np.empty(self._n_coef)
        self._a[-1] = 1.0
        # gather indices of the per-step coefficients
        self._g_cell = self._w_block[own]
        self._mu_cell = self._q_dof[own]
        ap = self._vert_local[:, :, 0]
        self._g_vert = self._p_block[kp[:, None], ap]
        if viscosity is not None:
            self._mu_vert = self._m_dof[kp[:, None], ap]
            if self.wall > 0.0:
                self._mu_wall = self._m_dof[self._wall_cells[:, None], self._wall_local]

    @property
    def size(self) -> int:
        """The number of COO entries of this rank."""
        return self._rows.size

    def attach(self, mat: PETSc.Mat) -> None:
        """Set the COO pattern on ``mat`` (once, before the matrix is used by a solver)."""
        mat.setPreallocationCOO(self._rows.copy(), self._cols.copy())

    def _coefficients(self) -> None:
        """The per-step coefficients a_q, a_±, d_P from the form's coefficient arrays."""
        a = self._a
        g = self.g_centre.x.array.reshape(-1, 2)[self._g_cell]  # owned cells
        r = self._r
        f_in = g[:, 0:1] * r[:, :, 0] + g[:, 1:2] * r[:, :, 1]
        visc = self.viscosity
        n = f_in.size
        if visc is None:
            a[:n] = np.maximum(f_in, 0.0).ravel()
        else:
            half = 0.5 * visc.cell.x.array[self._mu_cell]
            a[:n] = np.maximum(np.maximum(f_in, half[:, None] + 0.5 * f_in), 0.0).ravel()
        gv = self.g_vertex.x.array.reshape(-1, 2)[self._g_vert]  # (facets, points, 2)
        nrm = self._vert_n
        gn = gv[:, :, 0] * nrm[:, :, 0] + gv[:, :, 1] * nrm[:, :, 1]
        out = a[n : n + 2 * gn.size].reshape(-1, 2, 2)  # [facet, point, side]
        if visc is None:
            np.maximum(-gn, 0.0, out=out[:, :, 0])
            np.maximum(gn, 0.0, out=out[:, :, 1])
        else:
            d = visc.vertex.x.array[self._mu_vert] * self._vert_d
            out[:, :, 0] = np.maximum(np.maximum(-gn, d - 0.5 * gn), 0.0)
            out[:, :, 1] = np.maximum(np.maximum(gn, d + 0.5 * gn), 0.0)
        n += 2 * gn.size
        if self.wall > 0.0:
            d_wall = self.wall * visc.vertex.x.array[self._mu_wall] * self._wall_d
            a[n : n + d_wall.size] = d_wall.ravel()

    def values(self) -> np.ndarray:
        """The COO values of the operator for the current coefficients."""
        self._coefficients()
        return self._map @ self._a

    def assemble(self, mat: PETSc.Mat) -> None:
        """Write the operator into ``mat`` (attached), overwriting all of its entries."""
        mat.setValuesCOO(self.values(), addv=PETSc.InsertMode.INSERT_VALUES)


def assemble_transport(mat: PETSc.Mat, transport: FacetTransport | None, form, bc) -> None:
    """Write the transport operator into ``mat``, from facet arrays or from its UFL form.

    ``form`` (with the wall condition ``bc``) is assembled when ``transport`` is None
    (triangles, mixtures, :data:`ENABLED` off).
    """
    if transport is not None:
        transport.assemble(mat)
        return
    mat.zeroEntries()
    dolfinx.fem.petsc.assemble_matrix(mat, form, bcs=[bc])
    mat.assemble()
