"""Box-constrained quadratic programs by a primal–dual active set (semismooth Newton) method.

Both set-valued parts of the model are such problems on the staggered grid:

- the packing switch (thesis 2.19/2.28): p >= 0 ⊥ w = q + L p >= 0, with L a weighted graph
  Laplacian (symmetric M-matrix) — the KKT system of min ½ pᵀLp + qᵀp, p >= 0;
- Coulomb friction as bounded link impulses: min ½ λᵀAλ + bᵀλ, -Λ <= λ <= Λ, with A = C M⁻¹ Cᵀ
  (tridiagonal per chain of velocity dofs).

For an M-matrix the active-set iteration converges monotonically in finitely many steps (the
complementarity is checked directly, not through a residual norm, so mixed-scale rows do not
cause false failures). Each iteration is one sparse solve on the free (inactive) set.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.lapack import dgtsv

__all__ = ["BoxQPResult", "Tridiagonal", "physical_kkt", "solve_box_qp"]


#: Relative round-off of a row of A x + b (a few terms of doubles): 8 ε.
ROUNDOFF = 8.0 * np.finfo(float).eps


class Tridiagonal:
    """A symmetric tridiagonal matrix held by its diagonal and superdiagonal (friction chains).

    It takes the place of the sparse matrix in :func:`solve_box_qp` (``tridiagonal=True``):
    the same products, without SciPy's per-call sparse overhead (which dominated the species'
    friction solves: thousands of small QPs per run). ``A @ x`` sums each row in the order of
    the CSR matrix that SciPy's product C diag(w) Cᵀ + diag(ε) holds —
    (A[i, i] x[i] + A[i, i+1] x[i+1]) + A[i, i−1] x[i−1] — so that results are bitwise those of
    the sparse path it replaces (checked in tests/fv/test_fv_lcp.py).
    """

    def __init__(self, diag: np.ndarray, sup: np.ndarray):
        self.diag = np.asarray(diag, dtype=float)
        self.sup = np.asarray(sup, dtype=float)
        if self.sup.shape != (max(self.diag.size - 1, 0),):
            raise ValueError(f"superdiagonal of {self.sup.size} entries for a diagonal of"
                             f" {self.diag.size}")
        self.shape = (self.diag.size, self.diag.size)

    def diagonal(self, k: int = 0) -> np.ndarray:
        """The diagonal (k = 0) or the super/subdiagonal (k = ±1)."""
        if k == 0:
            return self.diag
        if abs(k) == 1:
            return self.sup
        raise ValueError(f"a tridiagonal matrix has no diagonal {k}")

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        y = self.diag * x
        y[:-1] += self.sup * x[1:]
        y[1:] += self.sup * x[:-1]
        return y

    def __getitem__(self, key):
        """A diagonal block ``A[sl, sl]`` (a slice with step 1), as a :class:`Tridiagonal`."""
        rows, cols = key
        if rows != cols or not isinstance(rows, slice) or rows.step not in (None, 1):
            raise IndexError("only diagonal blocks A[sl, sl] of a tridiagonal matrix")
        start, stop, _ = rows.indices(self.diag.size)
        return Tridiagonal(self.diag[start:stop], self.sup[start:max(stop - 1, start)])

    def tocsr(self) -> sp.csr_matrix:
        """The same matrix as CSR."""
        return sp.diags([self.sup, self.diag, self.sup], [-1, 0, 1], format="csr")


@dataclass
class BoxQPResult:
    """Solution of a box-constrained QP.

    Attributes:
        x: the minimiser.
        grad: A x + b at the solution (the "slack" w of an LCP).
        iterations: active-set iterations used.
        converged: True when the active set stopped changing and the KKT conditions hold.
        kkt_error: largest violation of the KKT conditions (scaled by diag(A), or absolute when
            a ``grad_tol`` was given).
    """

    x: np.ndarray
    grad: np.ndarray
    iterations: int
    converged: bool
    kkt_error: float


def solve_box_qp(
    A: sp.spmatrix | Tridiagonal,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x0: np.ndarray | None = None,
    max_iterations: int = 50,
    tol: float = 1e-10,
    tridiagonal: bool = False,
    grad_tol: float | None = None,
    cache: dict | None = None,
    permc_spec: str | None = None,
) -> BoxQPResult:
    """Minimise ½ xᵀAx + bᵀx subject to lower <= x <= upper (A symmetric positive definite).

    Bounds may be infinite. The method is the primal–dual active set method of Hintermüller, Ito
    and Kunisch (2002), scaled by diag(A) so that rows of different physical scale are treated
    alike.

    Args:
        A: sparse SPD (or an M-matrix that is nonsingular on every free set).
        b: linear term.
        lower: lower bounds (``-np.inf`` allowed).
        upper: upper bounds (``np.inf`` allowed).
        x0: initial guess (its clip to the bounds is used).
        max_iterations: limit of active-set iterations.
        tol: relative KKT tolerance.
        tridiagonal: A is tridiagonal (friction chains): free sets are solved by a banded
            O(n) solver instead of a sparse factorisation. Implied when A is a
            :class:`Tridiagonal`.
        grad_tol: absolute tolerance on the gradient A x + b where it should vanish or keep its
            sign (a physical quantity: a relative velocity, a volume rate); when given it
            replaces the scaled test ``tol``. A row's residual is not asked to be below the
            round-off of its own evaluation, :data:`ROUNDOFF` (|A||x| + |b|): a trace's floor
            mass makes friction rows of 1e10 m/s terms that cancel (dry A1.4 trace scene,
            tests/fv/test_fv_species.py: a settled active set with 5.7e-6 m/s left, 2 ulps
            of its 2.2e10 m/s terms, against 1e-7).
        cache: a dict kept by the caller between calls: the sparse factorisation of the last
            free-set matrix is reused when the matrix and the free set are unchanged (the
            common case near convergence of an outer iteration).
        permc_spec: SuperLU's column ordering of the free-set factorisations (None: SciPy's
            default, COLAMD); ``"MMD_AT_PLUS_A"`` suits matrices of symmetric pattern.

    Returns:
        A :class:`BoxQPResult`.
    """
    if isinstance(A, Tridiagonal):
        tridiagonal = True
    elif not (sp.issparse(A) and A.format == "csr"):
        A = sp.csr_matrix(A)
    n = b.shape[0]
    if n == 0:
        return BoxQPResult(np.zeros(0), np.zeros(0), 0, True, 0.0)
    diag = A.diagonal().copy()
    sup = A.diagonal(1) if tridiagonal else None
    diag[~(diag > 1e-300)] = 1.0
    x = np.clip(np.zeros(n) if x0 is None else x0.astype(float), lower, upper)
    scale = max(np.max(np.abs(b) / diag), np.max(np.abs(np.where(np.isfinite(upper), upper, 0))),
                np.max(np.abs(np.where(np.isfinite(lower), lower, 0))), 1e-300)
    prev = None
    it = 0
    for it in range(1, max_iterations + 1):
        grad = A @ x + b
        trial = x - grad / diag
        at_up = trial > upper
        at_lo = trial < lower
        state = at_up.astype(np.int8) - at_lo.astype(np.int8)
        if prev is not None and np.array_equal(state, prev):
            break
        prev = state
        free = ~(at_up | at_lo)
        x = np.where(at_up, upper, np.where(at_lo, lower, x))
        if free.any():
            xf = np.where(free, 0.0, x)
            rhs = -(b + A @ xf)[free]
            if tridiagonal:
                x[free] = _solve_tridiagonal_subset(diag, sup, np.nonzero(free)[0], rhs)
            else:
                x[free] = _sparse_free_solve(A, free, rhs, cache, permc_spec)
    grad = A @ x + b
    if grad_tol is not None:
        err = _kkt_error(x, grad, lower, upper, np.ones_like(diag), 1.0)
        converged = err <= grad_tol
        if not converged:  # above the tolerance only by the round-off of A x + b?
            noise = ROUNDOFF * (_abs_product(A, x) + np.abs(b))
            converged = _kkt_error(x, grad, lower, upper, np.ones_like(diag), 1.0,
                                   noise) <= grad_tol
    else:
        err = _kkt_error(x, grad, lower, upper, diag, scale)
        converged = err <= tol
    return BoxQPResult(x, grad, it, bool(converged), float(err))


def _sparse_free_solve(A, free, rhs, cache, permc_spec=None):
    """Solve A[free][:, free] x = rhs with SuperLU, reusing the factorisation from ``cache``."""
    if free.sum() == 1:
        return rhs / A[free][:, free].toarray()[0, 0]
    key = None
    if cache is not None:
        key = (hash(free.tobytes()), hash(A.data.tobytes()), hash(A.indices.tobytes()))
        if cache.get("key") == key:
            return cache["lu"].solve(rhs)
    sub = A[free][:, free].tocsc()
    lu = spla.splu(sub) if permc_spec is None else spla.splu(sub, permc_spec=permc_spec)
    if cache is not None:
        cache["key"], cache["lu"] = key, lu
    return lu.solve(rhs)


def _solve_tridiagonal_subset(diag, sup, idx, rhs):
    """Solve A[idx][:, idx] x = rhs for a tridiagonal A given by its diagonal and superdiagonal."""
    n = idx.size
    if n == 1:
        return rhs / diag[idx]
    consecutive = idx[1:] == idx[:-1] + 1
    off = np.where(consecutive, sup[np.minimum(idx[:-1], sup.size - 1)], 0.0)
    # LAPACK's gtsv, as scipy.linalg.solve_banded((1, 1), ...) calls it, without its checks
    _, _, _, x, info = dgtsv(off, diag[idx], off.copy(), rhs)
    if info > 0:
        raise np.linalg.LinAlgError("singular tridiagonal free set")
    return x


def _abs_product(A, x) -> np.ndarray:
    """|A| |x|, the size of the terms of every row of A x."""
    ax = np.abs(x)
    if isinstance(A, Tridiagonal):
        return Tridiagonal(np.abs(A.diag), np.abs(A.sup)) @ ax
    return abs(A) @ ax


def _kkt_error(x, grad, lower, upper, diag, scale, noise=0.0) -> float:
    """Largest scaled violation of: x in bounds, grad = 0 where free, sign conditions at bounds.

    ``noise``: per row, the part of the gradient's violation that is round-off (not counted).
    """
    viol_bounds = np.maximum(lower - x, 0) + np.maximum(x - upper, 0)
    atol = 1e-14 * scale  # np.isclose(x, bound, rtol=0, atol) for a finite x, without its cost
    at_lo = (np.abs(x - lower) <= atol) & np.isfinite(lower)
    at_up = (np.abs(x - upper) <= atol) & np.isfinite(upper)
    g = grad / diag
    viol_grad = np.where(at_lo, np.maximum(-g, 0), np.where(at_up, np.maximum(g, 0), np.abs(g)))
    viol_grad = np.where(at_lo & at_up, 0.0, viol_grad)  # lower == upper: x is fixed
    viol_grad = np.maximum(viol_grad - noise / diag, 0.0)
    return float(np.max(viol_bounds + viol_grad) / scale)


def physical_kkt(A, b, lower, upper, res, scale, tol):
    """The KKT test of a row-scaled problem on its unscaled rows, after one refinement step.

    The active set of ``res`` is kept; one step of iterative refinement on its free set
    (a fresh factorisation) removes the round-off of the first solve, and the complementarity
    is then checked on the rows divided by their ``scale``.
    Used by the species' packing rows, scaled by 1/Xα (:mod:`femgran.fv.species`,
    :mod:`femgran.fv.species_fluid`): for a species of share Xα << 1 the scaled test asks
    1/Xα times more than the tolerance on the volume rates themselves.
    """
    x = res.x.copy()
    free = (x > lower) & (x < upper)
    if free.any():
        r = -(A @ x + b)[free]
        x[free] += spla.splu(A[free][:, free].tocsc(), permc_spec="MMD_AT_PLUS_A").solve(r)
    grad = A @ x + b
    err = _kkt_error(x, grad / scale, lower, upper, np.ones_like(x), 1.0)
    return dataclasses.replace(res, x=x, grad=grad, converged=bool(err <= tol), kkt_error=err)
