r"""The joint pressure operator and its right-hand side from facet arrays, without UFL assembly.

The joint pressure problem of the fluid phase (:class:`femgran.fem.fluid.FluidPhase`) is written
as the UFL forms ``f_joint`` and ``f_joint_rhs``: on the blocked DQ0 unknowns P = (P_0, …, P_{nb−1})
of every cell, block row i of facet e between the cells + and − is

    ω_i⁺ s_i⁺ T_i⁺ − ω_i⁻ s_i⁻ T_i⁻  times  Σ_j K_ij (P_j⁺ − P_j⁻)   (operator)
    ω_i⁺ s_i⁺ T_i⁺ − ω_i⁻ s_i⁻ T_i⁻  times  Φ_i                       (right-hand side)

with ω the donor weights of the row (1 for the mixture row), s the row scale Δt/|K| of the
cell, K_ij = |k_ij·n| |e| the facet coefficient (the dof value of an RT function: its normal
component is constant along the facet) and Φ_i the facet flux of the row's velocity, plus a
cell term per block row. Every term is a product of per-facet and per-cell numbers, so the forms
are sparse products of the facet–cell incidence: this module assembles them from the facet
arrays the solver already holds, the operator through PETSc's COO interface (pattern set once,
values written in one call) and the right-hand side by bincounts and one reverse scatter.
The UFL forms stay the definition; ``tests/fem/test_joint.py`` checks both agree to round-off
in serial and on 2 ranks.

Measured (thesis grid of set 1, 17 640 cells, serial, 0.3 → 0.33 s from a checkpoint): the
operator 4.3 ms and the right-hand side with its row factors 2.2 ms an assembly, against 33.9 and
14.5 ms for the UFL forms (a second job on the other core); the segment 35.8 s against 38.8 s
idle, the same front to 10 digits.
"""

from __future__ import annotations

import dolfinx.la
import numpy as np
from dolfinx import fem
from petsc4py import PETSc

__all__ = ["FacetJoint"]


class FacetJoint:
    """Algebraic assembly of a blocked DQ0 facet operator (see the module docs).

    Args:
        solver: the FEM solver (its geometry built: ``inner``, ``_sides_cells``).
        space: the blocked DQ0 space of the unknowns (block size ``nb``).

    Attributes:
        mat: the operator (PETSc AIJ with the COO pattern of the interior facets).
        nb: the block size.
    """

    def __init__(self, solver, space):
        s = solver
        imap = space.dofmap.index_map
        nb = self.nb = space.dofmap.index_map_bs
        self._n_owned = imap.size_local
        self._n_local = imap.size_local + imap.num_ghosts
        # the owned interior facets (each assembled once, on its owner rank, as DOLFINx does)
        self.facets = np.flatnonzero(s.inner[: s._nv] > 0.0)
        q_from, q_to = (cells[self.facets] for cells in s._sides_cells)  # Q dofs, + and −
        block = np.empty(s.Q.dofmap.index_map.size_local + s.Q.dofmap.index_map.num_ghosts,
                         dtype=np.int64)
        block[s.Q.dofmap.list[:, 0]] = space.dofmap.list[:, 0]
        self._cells = (q_from, q_to)  # local Q dofs of side + (from) and side − (to)
        self._blocks = (block[q_from], block[q_to])  # local blocks of the space
        g_plus, g_minus = (imap.local_to_global(b.astype(np.int32)) for b in self._blocks)
        # entries per facet (i, j, r, c): row block i of side r, column block j of side c
        i, j = np.meshgrid(np.arange(nb), np.arange(nb), indexing="ij")
        i, j = i.ravel(), j.ravel()
        g = np.stack([g_plus, g_minus])  # (2, nf)
        rows, cols = [], []
        for r in range(2):
            for c in range(2):
                rows.append(nb * g[r][:, None] + i[None, :])
                cols.append(nb * g[c][:, None] + j[None, :])
        rows = np.stack(rows, axis=1).ravel()  # (nf, 4 sides, nb², ) in that order
        cols = np.stack(cols, axis=1).ravel()
        # the sign of each (row side, column side): + on the diagonal sides, − across
        self._side_sign = np.array([1.0, -1.0, -1.0, 1.0])
        mat = PETSc.Mat().create(comm=s.comm)
        mat.setSizes([(nb * self._n_owned, PETSc.DETERMINE)] * 2)
        mat.setType(PETSc.Mat.Type.AIJ)
        mat.setBlockSize(nb)
        mat.setPreallocationCOO(rows.astype(PETSc.IntType), cols.astype(PETSc.IntType))
        self.mat = mat
        self._scatter = fem.Function(space)  # its vector adds the ghost rows to their owners

    def cell_values(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A local Q array's values in the + and − cells of every assembled facet."""
        return values[self._cells[0]], values[self._cells[1]]

    def facet_values(self, local: np.ndarray) -> np.ndarray:
        """A local RT array's values (dof units) on every assembled facet."""
        return local[self.facets]

    def assemble_matrix(self, K: np.ndarray, rows_plus: np.ndarray,
                        rows_minus: np.ndarray) -> None:
        """Writes the operator's values.

        Args:
            K: (nb, nb, nf) facet coefficients K_ij (their absolute values are used, as |k·n|).
            rows_plus: (nb, nf) row factors ω_i s_i of the + cells.
            rows_minus: (nb, nf) row factors of the − cells.
        """
        nb = self.nb
        K = np.abs(K)
        r = np.stack([rows_plus, rows_plus, rows_minus, rows_minus])  # by row side
        # value[f, side, i, j] = sign(side) · row_i(side) · K_ij
        vals = (self._side_sign[:, None, None, None] * r[:, :, None, :] * K[None, :, :, :])
        vals = np.moveaxis(vals, 3, 0).reshape(-1, 4, nb * nb)  # (nf, side, i·nb + j)
        self.mat.setValuesCOO(np.ascontiguousarray(vals).ravel(),
                              addv=PETSc.InsertMode.INSERT_VALUES)

    def assemble_vector(self, flux: np.ndarray, rows_plus: np.ndarray, rows_minus: np.ndarray,
                        cell: np.ndarray) -> np.ndarray:
        """The right-hand side on the owned blocks (array of nb × owned cells, interleaved).

        Args:
            flux: (nb, nf) facet fluxes Φ_i (from side + to side −).
            rows_plus: (nb, nf) row factors of the + cells.
            rows_minus: (nb, nf) row factors of the − cells.
            cell: (nb, owned cells) the cell terms (already integrated).
        """
        nb, n = self.nb, self._n_local
        out = np.zeros(nb * n)
        for side, rows, sign in ((0, rows_plus, 1.0), (1, rows_minus, -1.0)):
            at = self._blocks[side]
            for i in range(nb):
                out[i::nb] += sign * np.bincount(at, weights=rows[i] * flux[i], minlength=n)
        fn = self._scatter
        fn.x.array[:] = out
        fn.x.scatter_reverse(dolfinx.la.InsertMode.add)
        res = fn.x.array[: nb * self._n_owned].copy()
        for i in range(nb):
            res[i::nb] += cell[i]
        return res
