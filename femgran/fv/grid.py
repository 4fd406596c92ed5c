"""The staggered (MAC) Cartesian grid of the thesis's scheme (Appendix, §3.2).

Scalars (c, p) live at cell centres, shape (nx, ny); the horizontal velocity u on vertical faces,
shape (nx + 1, ny); the vertical velocity v on horizontal faces, shape (nx, ny + 1). The walls of
the closed box carry zero normal velocity, so only interior faces are unknowns: u[1:-1, :] and
v[:, 1:-1]. Flattening is C order. Every operator here is a sparse matrix built once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from femgran.fv.lcp import Tridiagonal

__all__ = ["FaceLaplacian", "Grid", "Links", "chain_shift"]

#: Relative diagonal shift of the friction chains' C M⁻¹ Cᵀ (:meth:`Links.chain_operator`).
CHAIN_SHIFT = 1.0e-10


@dataclass(frozen=True)
class Links:
    """Pairs of velocity dofs of one component that exchange friction impulses.

    A link l joins dof ``a[l]`` to dof ``b[l]``; ``b[l] = -1`` means the wall (at rest, of
    infinite mass). ``C`` is the link–dof incidence (+1 at a, −1 at b), so that C u = u_a − u_b.
    Links are ordered chain by chain (wall, inner links, wall), so that C M⁻¹ Cᵀ is tridiagonal.
    """

    a: np.ndarray
    b: np.ndarray
    C: sp.csr_matrix
    cells: np.ndarray  # (n_links, 4) cells whose mean pressure loads the link (-1 = none)
    area: float  # m, length of the link's face in 2-D
    mean: sp.csr_matrix  # (n_links, n_cells): the mean over a link's loading cells
    CT: sp.csr_matrix = field(init=False, repr=False)  # Cᵀ, kept for the impulses Cᵀλ
    _shared: tuple = field(init=False, repr=False)  # the dof each link shares with the next

    def __post_init__(self):
        object.__setattr__(self, "CT", self.C.T.tocsr())  # (frozen dataclass)
        a, b = self.a, self.b
        if a.size == 0:
            object.__setattr__(self, "_shared", (np.zeros(0, int), np.zeros(0)))
            return
        # link l and l + 1 share at most one dof; C_l,k C_l+1,k is +1 for (a, a) or (b, b)
        # and −1 for (a, b) or (b, a)
        a0, a1, b0, b1 = a[:-1], a[1:], b[:-1], b[1:]
        cases = [(a0 == a1, a0, 1.0), (a0 == b1, a0, -1.0), ((b0 == a1) & (b0 >= 0), b0, -1.0),
                 ((b0 == b1) & (b0 >= 0), b0, 1.0)]
        dof, sign = np.full(a0.size, -1), np.zeros(a0.size)
        for hit, k, sg in cases:
            dof, sign = np.where(hit, k, dof), np.where(hit, sg, sign)
        # C M⁻¹ Cᵀ is tridiagonal only if no other two links share a dof
        gram = (abs(self.C) @ abs(self.C).T).tocoo()
        if np.any(np.abs(gram.row - gram.col) > 1):
            raise ValueError("links are not ordered in chains: C M⁻¹ Cᵀ is not tridiagonal")
        object.__setattr__(self, "_shared", (dof, sign))

    def tridiagonal(self, w: np.ndarray):
        """C diag(w) Cᵀ as a :class:`~femgran.fv.lcp.Tridiagonal` (bitwise the sparse product).

        Every entry is a sum of at most two products of w with ±1, so it is exact in any order.
        """
        w = np.asarray(w, dtype=float).ravel()
        diag = w[self.a] + np.where(self.b >= 0, w[np.maximum(self.b, 0)], 0.0)
        dof, sign = self._shared
        sup = np.where(dof >= 0, sign * w[np.maximum(dof, 0)], 0.0)
        return Tridiagonal(diag, sup)

    def chain_operator(self, w: np.ndarray):
        """C diag(w) Cᵀ of the friction QPs, its diagonal shifted by :data:`CHAIN_SHIFT`.

        A chain held by walls at both ends has one more link than dofs, so C M⁻¹ Cᵀ is singular
        there (a uniform internal impulse moves nothing); the relative shift picks the smallest
        such impulse and leaves the velocities unchanged. Rows without mass (w = 0 on both
        dofs: a species absent from the links) get 1.
        """
        op = self.tridiagonal(w)
        return Tridiagonal(op.diag + chain_shift(op.diag), op.sup)


def chain_shift(diag: np.ndarray) -> np.ndarray:
    """The diagonal shift of a friction chain operator (:meth:`Links.chain_operator`)."""
    return np.where(diag > 0, CHAIN_SHIFT * diag, 1.0)


@dataclass(frozen=True)
class Grid:
    """A uniform staggered grid on [0, length] × [0, height]."""

    nx: int
    ny: int
    length: float
    height: float
    dx: float = field(init=False)
    dy: float = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "dx", self.length / self.nx)
        object.__setattr__(self, "dy", self.height / self.ny)

    @classmethod
    def for_channel(cls, length: float, height: float, dx: float) -> "Grid":
        """The grid of cell size close to ``dx`` that fits the channel exactly."""
        return cls(max(2, round(length / dx)), max(2, round(height / dx)), length, height)

    # -- sizes and coordinates ---------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        """Number of cells."""
        return self.nx * self.ny

    @property
    def n_u(self) -> int:
        """Number of interior u dofs."""
        return (self.nx - 1) * self.ny

    @property
    def n_v(self) -> int:
        """Number of interior v dofs."""
        return self.nx * (self.ny - 1)

    @property
    def xc(self) -> np.ndarray:
        """Cell-centre x (m), shape (nx,)."""
        return (np.arange(self.nx) + 0.5) * self.dx

    @property
    def yc(self) -> np.ndarray:
        """Cell-centre y (m), shape (ny,)."""
        return (np.arange(self.ny) + 0.5) * self.dy

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates, each of shape (nx, ny)."""
        return np.meshgrid(self.xc, self.yc, indexing="ij")

    @property
    def cell_volume(self) -> float:
        """Cell area ΔxΔy (m^2, per metre of depth)."""
        return self.dx * self.dy

    # -- operators (built once, cached) --------------------------------------------------------
    def _cell(self, i, j):
        return np.asarray(i) * self.ny + np.asarray(j)

    def grad_u(self) -> sp.csr_matrix:
        """(p_E − p_W)/Δx at interior u faces: shape (n_u, n_cells)."""
        return self._cached("_gu", self._build_grad_u)

    def grad_v(self) -> sp.csr_matrix:
        """(p_N − p_S)/Δy at interior v faces: shape (n_v, n_cells)."""
        return self._cached("_gv", self._build_grad_v)

    def div_u(self) -> sp.csr_matrix:
        """Outward volume flux of cells through interior u faces per unit velocity: Δy (±1)."""
        return self._cached("_du", lambda: sp.csr_matrix(-self.dy * self.dx * self.grad_u().T))

    def div_v(self) -> sp.csr_matrix:
        """Outward volume flux of cells through interior v faces per unit velocity: Δx (±1)."""
        return self._cached("_dv", lambda: sp.csr_matrix(-self.dx * self.dy * self.grad_v().T))

    def div_u_sides(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """:meth:`div_u` split into the rows of the cell west (−) and east (+) of each face."""
        return self._cached("_dus", lambda: _split_sides(self.div_u()))

    def div_v_sides(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """:meth:`div_v` split into the rows of the cell south (−) and north (+) of each face."""
        return self._cached("_dvs", lambda: _split_sides(self.div_v()))

    def face_laplacian(self, n_blocks: int = 1) -> "FaceLaplacian":
        """The packing LCPs' operator for ``n_blocks`` species (:class:`FaceLaplacian`)."""
        return self._cached(f"_fl{n_blocks}", lambda: FaceLaplacian(self, n_blocks))

    def _cached(self, name, build):
        cache = self.__dict__.setdefault("_cache", {})
        if name not in cache:
            cache[name] = build()
        return cache[name]

    def _build_grad_u(self):
        i, j = np.meshgrid(np.arange(1, self.nx), np.arange(self.ny), indexing="ij")
        rows = np.arange(self.n_u)
        r = np.concatenate([rows, rows])
        c = np.concatenate([self._cell(i, j).ravel(), self._cell(i - 1, j).ravel()])
        d = np.concatenate([np.ones(self.n_u), -np.ones(self.n_u)]) / self.dx
        return sp.csr_matrix((d, (r, c)), shape=(self.n_u, self.n_cells))

    def _build_grad_v(self):
        i, j = np.meshgrid(np.arange(self.nx), np.arange(1, self.ny), indexing="ij")
        rows = np.arange(self.n_v)
        r = np.concatenate([rows, rows])
        c = np.concatenate([self._cell(i, j).ravel(), self._cell(i, j - 1).ravel()])
        d = np.concatenate([np.ones(self.n_v), -np.ones(self.n_v)]) / self.dy
        return sp.csr_matrix((d, (r, c)), shape=(self.n_v, self.n_cells))

    # -- interpolation of cell values to faces ---------------------------------------------------
    def to_u(self, q: np.ndarray) -> np.ndarray:
        """Mean of the two cells beside each interior u face: (nx − 1, ny)."""
        return 0.5 * (q[1:, :] + q[:-1, :])

    def to_v(self, q: np.ndarray) -> np.ndarray:
        """Mean of the two cells beside each interior v face: (nx, ny − 1)."""
        return 0.5 * (q[:, 1:] + q[:, :-1])

    def upwind_u(self, q: np.ndarray, u_int: np.ndarray) -> np.ndarray:
        """Donor-cell value of q at interior u faces for the velocity u_int (nx − 1, ny)."""
        return np.where(u_int >= 0.0, q[:-1, :], q[1:, :])

    def upwind_v(self, q: np.ndarray, v_int: np.ndarray) -> np.ndarray:
        """Donor-cell value of q at interior v faces for the velocity v_int (nx, ny − 1)."""
        return np.where(v_int >= 0.0, q[:, :-1], q[:, 1:])

    @staticmethod
    def cell_average(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face velocities (walls included) averaged to the cell centres (m/s)."""
        return 0.5 * (u[1:, :] + u[:-1, :]), 0.5 * (v[:, 1:] + v[:, :-1])

    def cell_gradient(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Velocity gradient ∂u_i/∂x_j at the cell centres, shape (nx, ny, 2, 2) (1/s).

        The normal derivatives from the cell's two faces; the tangential ones from the
        cell-centred velocities (central inside, one-sided at the walls). Used by the
        collisional stress and by k–ε's shear production.
        """
        uc, vc = self.cell_average(u, v)
        grad = np.zeros((self.nx, self.ny, 2, 2))
        grad[..., 0, 0] = (u[1:, :] - u[:-1, :]) / self.dx
        grad[..., 1, 1] = (v[:, 1:] - v[:, :-1]) / self.dy
        grad[..., 0, 1] = np.gradient(uc, self.dy, axis=1)
        grad[..., 1, 0] = np.gradient(vc, self.dx, axis=0)
        return grad

    def divergence(self, fu: np.ndarray, fv: np.ndarray) -> np.ndarray:
        """Net outflow of each cell (m^2/s) for face fluxes per unit length on interior faces."""
        out = np.zeros((self.nx, self.ny))
        out[:-1, :] += fu * self.dy
        out[1:, :] -= fu * self.dy
        out[:, :-1] += fv * self.dx
        out[:, 1:] -= fv * self.dx
        return out

    # -- friction links --------------------------------------------------------------------------
    def links_u(self) -> Links:
        """Vertical links between u dofs (τ_xy, thesis 2.20), plus bed and lid links."""
        return self._cached("_lu", self._build_links_u)

    def links_v(self) -> Links:
        """Horizontal links between v dofs (τ_yx, thesis 2.20), plus side-wall links."""
        return self._cached("_lv", self._build_links_v)

    def _build_links_u(self) -> Links:
        # chains along each u column, in order: bed link, the ny − 1 inner links, lid link
        nxu, ny = self.nx - 1, self.ny
        idx = np.arange(nxu * ny).reshape(nxu, ny)
        wall = -np.ones((nxu, 1), int)
        a = np.concatenate([idx[:, :1], idx[:, :-1], idx[:, -1:]], axis=1)
        b = np.concatenate([wall, idx[:, 1:], wall], axis=1)
        fi = np.arange(1, self.nx)[:, None]  # face index i of each chain
        below = np.concatenate([np.zeros((1,), int), np.arange(ny)])[None, :]  # row under link
        above = np.concatenate([np.arange(ny), [ny - 1]])[None, :]
        has_below = np.concatenate([[False], np.ones(ny, bool)])[None, :].repeat(nxu, 0)
        has_above = np.concatenate([np.ones(ny, bool), [False]])[None, :].repeat(nxu, 0)
        none = -np.ones((nxu, ny + 1), int)
        cells = np.stack(
            [
                np.where(has_below, self._cell(fi - 1, below), none),
                np.where(has_below, self._cell(fi, below), none),
                np.where(has_above, self._cell(fi - 1, above), none),
                np.where(has_above, self._cell(fi, above), none),
            ],
            axis=2,
        )
        # the bed link is loaded by the bottom cells, the lid link by the top cells
        return _links(a.ravel(), b.ravel(), cells.reshape(-1, 4), nxu * ny, self.dx,
                      self.n_cells)

    def _build_links_v(self) -> Links:
        # chains along each v row, in order: left-wall link, the nx − 1 inner links, right wall
        nx, nyv = self.nx, self.ny - 1
        idx = np.arange(nx * nyv).reshape(nx, nyv).T  # (nyv, nx): row-major along x
        wall = -np.ones((nyv, 1), int)
        a = np.concatenate([idx[:, :1], idx[:, :-1], idx[:, -1:]], axis=1)
        b = np.concatenate([wall, idx[:, 1:], wall], axis=1)
        fj = np.arange(1, self.ny)[:, None]  # face index j of each chain
        left = np.concatenate([np.zeros((1,), int), np.arange(nx)])[None, :]
        right = np.concatenate([np.arange(nx), [nx - 1]])[None, :]
        has_left = np.concatenate([[False], np.ones(nx, bool)])[None, :].repeat(nyv, 0)
        has_right = np.concatenate([np.ones(nx, bool), [False]])[None, :].repeat(nyv, 0)
        none = -np.ones((nyv, nx + 1), int)
        cells = np.stack(
            [
                np.where(has_left, self._cell(left, fj - 1), none),
                np.where(has_left, self._cell(left, fj), none),
                np.where(has_right, self._cell(right, fj - 1), none),
                np.where(has_right, self._cell(right, fj), none),
            ],
            axis=2,
        )
        return _links(a.ravel(), b.ravel(), cells.reshape(-1, 4), nx * nyv, self.dy,
                      self.n_cells)


def _links(a, b, cells, n_dofs, area, n_cells) -> Links:
    n = a.shape[0]
    valid = cells >= 0
    weight = (valid / np.maximum(valid.sum(axis=1, keepdims=True), 1))[valid]
    rows_m = np.repeat(np.arange(n), 4).reshape(n, 4)[valid]
    mean = sp.csr_matrix((weight, (rows_m, cells[valid])), shape=(n, n_cells))
    rows = np.concatenate([np.arange(n), np.arange(n)[b >= 0]])
    cols = np.concatenate([a, b[b >= 0]])
    vals = np.concatenate([np.ones(n), -np.ones(int((b >= 0).sum()))])
    C = sp.csr_matrix((vals, (rows, cols)), shape=(n, n_dofs))
    return Links(a=a, b=b, C=C, cells=cells, area=area, mean=mean)


def _split_sides(div: sp.csr_matrix):
    """Split a face→cell divergence into its two sides.

    The lower-index cell (west/south neighbour) sees the face as outflow (+), the higher-index
    cell (east/north) as inflow (−).
    """
    coo = div.tocoo()
    low = coo.data > 0  # the west/south cell sees the face as its outflow side (+)
    shape = div.shape
    west = sp.csr_matrix((coo.data[low], (coo.row[low], coo.col[low])), shape=shape)
    east = sp.csr_matrix((coo.data[~low], (coo.row[~low], coo.col[~low])), shape=shape)
    return west, east


class FaceLaplacian:
    """The weighted face Laplacians of the packing LCPs, assembled from face arrays.

    One block is −Σ_{u, v} (D_lo diag(ω_lo d) + D_hi diag(ω_hi d)) diag(c) G: the donor-weighted
    divergence of the velocity response d c ∇p (:meth:`Grid.div_u_sides`, :meth:`Grid.grad_u`).
    Every entry is formed as SciPy's chain of sparse products forms it — ((D ω d) c) G per face,
    the two u faces and the two v faces of a cell summed separately, then added — so the
    values are bitwise those of the products (tests/fv/test_fv_lcp.py); the matrix holds them
    in a 5-point pattern built once, in column order (the products left rows unsorted, so
    sums over a row, A x, round differently), exact zeros dropped as the products drop them.
    It saves the products' per-call overhead (16.5 of 25 s of a profiled dry FV run, the
    ``dry-a2-2cm`` known-good case). Several blocks (species) share one pattern: block row α,
    block column β.
    """

    def __init__(self, grid: Grid, n_blocks: int = 1):
        self.n_cells = grid.n_cells
        self.n_blocks = n_blocks
        self._faces = []
        for (lo_m, hi_m), g in ((grid.div_u_sides(), grid.grad_u()),
                                (grid.div_v_sides(), grid.grad_v())):
            lo, hi = lo_m.tocoo(), hi_m.tocoo()
            nf = g.shape[0]
            if not (np.array_equal(np.sort(lo.col), np.arange(nf))
                    and np.array_equal(np.sort(hi.col), np.arange(nf))):
                raise ValueError("every face needs one cell on each side")
            cell_lo, d_lo = np.empty(nf, int), np.empty(nf)
            cell_hi, d_hi = np.empty(nf, int), np.empty(nf)
            cell_lo[lo.col], d_lo[lo.col] = lo.row, lo.data
            cell_hi[hi.col], d_hi[hi.col] = hi.row, hi.data
            gc = g.tocoo()
            g_lo, g_hi = np.zeros(nf), np.zeros(nf)
            at_lo = gc.col == cell_lo[gc.row]
            g_lo[gc.row[at_lo]] = gc.data[at_lo]
            g_hi[gc.row[~at_lo]] = gc.data[~at_lo]
            step = grid.ny if not self._faces else 1  # u faces join cells ny apart, v faces 1
            if not np.array_equal(cell_hi - cell_lo, np.full(nf, step)):
                raise ValueError("faces out of the grid's order")
            self._faces.append((cell_lo, cell_hi, d_lo, d_hi, g_lo, g_hi))
        # the pattern of one block row: per cell, in column order, its W, S, C, N, E neighbours
        ny, n = grid.ny, grid.n_cells
        cell = np.arange(n)
        offsets = np.array([-ny, -1, 0, 1, ny])
        i, j = np.divmod(cell, ny)
        inside = np.stack([i > 0, j > 0, np.ones(n, bool), j < ny - 1, i < grid.nx - 1], 1)
        cols = cell[:, None] + offsets[None, :]
        # every row of the block matrix, all blocks of its block row, block by block:
        # (n_blocks · n, n_blocks, 5) slots, their columns (0 where outside the grid)
        ok = np.broadcast_to(inside[:, None, :], (n, n_blocks, 5))
        block_cols = np.arange(n_blocks)[None, :, None] * n + cols[:, None, :]
        self._slot_ok = np.tile(ok, (n_blocks, 1, 1))
        self._cols = np.tile(np.where(ok, block_cols, 0), (n_blocks, 1, 1))

    def block(self, weights, c=None) -> np.ndarray:
        """One block's values in the 5-point slots, shape (n_cells, 5).

        Args:
            weights: (ω_lo d, ω_hi d) of the u faces and of the v faces: four face arrays.
            c: (c_u, c_v), the face factor (a species' volume fraction, or the void fraction),
                or None (none: the monodisperse operator).
        """
        n = self.n_cells
        vals = np.zeros((n, 5))
        diag = []
        for k, (cell_lo, cell_hi, d_lo, d_hi, g_lo, g_hi) in enumerate(self._faces):
            t_lo = d_lo * np.ravel(weights[2 * k])
            t_hi = d_hi * np.ravel(weights[2 * k + 1])
            if c is not None:
                t_lo, t_hi = t_lo * np.ravel(c[k]), t_hi * np.ravel(c[k])
            # a cell's two faces of this direction (as the lo and as the hi cell)
            diag.append(np.bincount(cell_lo, t_lo * g_lo, minlength=n)
                        + np.bincount(cell_hi, t_hi * g_hi, minlength=n))
            far, near = (4, 0) if k == 0 else (3, 1)  # E/W for u faces, N/S for v faces
            vals[cell_lo, far] = -(t_lo * g_hi)
            vals[cell_hi, near] = -(t_hi * g_lo)
        vals[:, 2] = -(diag[0] + diag[1])
        return vals

    def matrix(self, blocks, scale=None, rows=None) -> sp.csr_matrix:
        """The (n_blocks · n_cells)² matrix of the blocks, restricted to ``rows`` (a mask).

        Args:
            blocks: ``blocks[a][b]``, each from :meth:`block` (or a sum of two of them).
            scale: per-row factors (applied as diag(scale) @ L), or None.
            rows: boolean mask of the rows and columns to keep, or None (all).
        """
        nb, n = self.n_blocks, self.n_cells
        vals = np.stack([np.stack([blocks[a][b] for b in range(nb)], 1) for a in range(nb)])
        vals = vals.reshape(nb * n, nb, 5)
        if scale is not None:
            vals = scale[:, None, None] * vals
        cols = self._cols
        keep = self._slot_ok & (vals != 0.0)
        if rows is not None:
            keep &= rows[:, None, None] & rows[cols]
            cols = (np.cumsum(rows) - 1)[cols]
            size = int(rows.sum())
            counts = keep.reshape(nb * n, -1).sum(1)[rows]
        else:
            size = nb * n
            counts = keep.reshape(nb * n, -1).sum(1)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        return sp.csr_matrix((vals[keep], cols[keep], indptr), shape=(size, size))

    def diagonal(self, blocks, scale=None) -> np.ndarray:
        """The diagonal of :meth:`matrix` (all rows)."""
        d = np.concatenate([blocks[a][a][:, 2] for a in range(self.n_blocks)])
        return d if scale is None else scale * d
