"""The friction chains' tridiagonal operator against the sparse product it replaces.

:class:`femgran.fv.lcp.Tridiagonal` and :meth:`femgran.fv.grid.Links.tridiagonal` stand for
C diag(w) Cᵀ (+ a diagonal shift) in every friction QP of the FV backend; they must give the
sparse path's numbers bit for bit (entries, products, the box-QP's iterates), so that the
speed-up changes no result.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from femgran.fv.grid import Grid, Links
from femgran.fv.lcp import Tridiagonal, solve_box_qp


@pytest.mark.parametrize("component", ["u", "v"])
def test_chain_operator_is_bitwise_the_sparse_product(component):
    rng = np.random.default_rng(3)
    grid = Grid(13, 9, 1.0, 0.7)
    links = grid.links_u() if component == "u" else grid.links_v()
    w = rng.uniform(0.1, 3.0, links.C.shape[1])
    A = (links.C @ sp.diags(w) @ links.C.T).tocsr()
    T = links.tridiagonal(w)
    assert np.array_equal(T.diagonal(), A.diagonal())
    assert np.array_equal(T.diagonal(1), A.diagonal(1))
    assert np.array_equal(T.tocsr().toarray(), A.toarray())
    A = (A + sp.diags(1e-10 * A.diagonal())).tocsr()
    T = Tridiagonal(T.diag + 1e-10 * T.diag, T.sup)
    for _ in range(10):
        x = rng.normal(size=A.shape[0]) * 10.0 ** rng.integers(-8, 4, A.shape[0])
        assert np.array_equal(T @ x, A @ x)
    # the box QP of a friction solve: the same iterates on both operators
    b = rng.normal(size=A.shape[0])
    bound = rng.uniform(0.0, 0.5, A.shape[0])
    ref = solve_box_qp(A, b, -bound, bound, tridiagonal=True, grad_tol=1e-12)
    got = solve_box_qp(T, b, -bound, bound, grad_tol=1e-12)
    assert ref.converged and got.converged and ref.iterations >= 2
    assert np.array_equal(got.x, ref.x) and got.iterations == ref.iterations
    sl = slice(5, 40)
    assert np.array_equal(T[sl, sl].tocsr().toarray(), A[sl, sl].toarray())


def test_links_that_are_not_chains_are_refused():
    # three links on one dof: C M⁻¹ Cᵀ couples links 0 and 2
    a, b = np.array([0, 0, 0]), np.array([-1, 1, 2])
    C = sp.csr_matrix((np.r_[np.ones(3), -np.ones(2)], (np.r_[0, 1, 2, 1, 2], np.r_[a, 1, 2])),
                      shape=(3, 3))
    with pytest.raises(ValueError, match="not tridiagonal"):
        Links(a=a, b=b, C=C, cells=-np.ones((3, 4), int), area=1.0,
              mean=sp.csr_matrix((3, 1)))


def _canonical(A):
    A = A.tocsr()
    A.sort_indices()
    return A


def _identical(A, B):
    return (A.shape == B.shape and np.array_equal(A.indptr, B.indptr)
            and np.array_equal(A.indices, B.indices) and np.array_equal(A.data, B.data))


@pytest.mark.parametrize("n_species", [1, 2, 3])
def test_face_laplacian_is_bitwise_the_sparse_products(n_species):
    """The packing LCPs' operator from face arrays: the entries (and the pattern without exact
    zeros) of the sparse products −Σ (D_lo ω_lo d + D_hi ω_hi d) diag(c) G it replaces, with
    the species' blocks (cross + own on the diagonal), row scaling and row selection."""
    rng = np.random.default_rng(7)
    gr = Grid(17, 11, 0.9, 0.55)
    (Du_lo, Du_hi), (Dv_lo, Dv_hi) = gr.div_u_sides(), gr.div_v_sides()
    Gu, Gv = gr.grad_u(), gr.grad_v()

    def face(n):  # weights of many scales, a third of them zero (empty donors)
        x = rng.uniform(0, 1, n) * 10.0 ** rng.integers(-6, 3, n)
        return np.where(rng.uniform(size=n) < 0.3, 0.0, x)

    fl = gr.face_laplacian(n_species)
    c0 = (face(gr.n_u), face(gr.n_v))
    ref = [[None] * n_species for _ in range(n_species)]
    got = [[None] * n_species for _ in range(n_species)]
    for a in range(n_species):
        wts = (face(gr.n_u), face(gr.n_u), face(gr.n_v), face(gr.n_v))
        ca = (face(gr.n_u), face(gr.n_v))
        Wu = Du_lo @ sp.diags(wts[0]) + Du_hi @ sp.diags(wts[1])
        Wv = Dv_lo @ sp.diags(wts[2]) + Dv_hi @ sp.diags(wts[3])
        if n_species == 1:  # the monodisperse operator: no face factor
            ref[0][0] = -(Wu @ Gu + Wv @ Gv)
            got[0][0] = fl.block(wts)
            break
        cross = -(Wu @ sp.diags(ca[0]) @ Gu + Wv @ sp.diags(ca[1]) @ Gv)
        own = -(Wu @ sp.diags(c0[0]) @ Gu + Wv @ sp.diags(c0[1]) @ Gv)
        g_cross, g_own = fl.block(wts, ca), fl.block(wts, c0)
        for b in range(n_species):
            ref[a][b] = cross + own if a == b else cross
            got[a][b] = g_cross + g_own if a == b else g_cross
    scale = rng.uniform(1.0, 100.0, n_species * gr.n_cells) if n_species > 1 else None
    L = sp.bmat(ref, format="csr")
    if scale is not None:
        L = sp.diags(scale) @ L
    L = _canonical(L)
    assert _identical(fl.matrix(got, scale=scale), L)
    assert np.array_equal(fl.diagonal(got, scale), L.diagonal())
    rows = L.diagonal() > 1e-2 * L.diagonal().max()
    assert 0 < rows.sum() < rows.size
    assert _identical(fl.matrix(got, scale=scale, rows=rows), _canonical(L[rows][:, rows]))


def test_friction_rows_of_a_trace_converge_to_their_round_off_not_below():
    """Rows of 1e10 m/s terms (a trace's floor mass, dry A1.4 trace scene) cancel to a few ulps
    (~1e-6 m/s), above the 1e-7 m/s tolerance: the box QP counts that as converged, and still
    refuses an iterate whose active set is wrong (violations far above the round-off)."""
    rng = np.random.default_rng(11)
    n = 60
    diag = rng.uniform(1e8, 1e9, n)
    sup = -0.45 * np.minimum(diag[:-1], diag[1:])
    A = Tridiagonal(diag, sup)
    b = rng.uniform(-4e10, 4e10, n)
    free = solve_box_qp(A, b, np.full(n, -np.inf), np.full(n, np.inf), grad_tol=1e-7)
    grad = A @ free.x + b
    assert np.abs(grad).max() > 1e-7  # the plain test cannot pass: round-off alone
    assert free.converged
    bound = np.full(n, 20.0)  # about half of the links at their bound
    boxed = solve_box_qp(A, b, -bound, bound, grad_tol=1e-7)
    assert boxed.converged and 0 < np.sum(np.abs(boxed.x) == 20.0) < n
    cut = solve_box_qp(A, b, -bound, bound, grad_tol=1e-7, max_iterations=1)
    assert not cut.converged and cut.kkt_error > 1.0


def test_a_long_friction_chain_gets_the_active_set_iterations_it_needs():
    """A vertical u-chain (161 links) of the dry a = 2 column at 0.25 cm, donor rule, t = 0.065 s.

    Its friction QP (saved from the run: operator, Cu*, bounds, the warm start) needs 59
    active-set iterations; with the former fixed limit of 50 the run stopped there (KKT error
    2e-6, even at Δt/64). The FV now allows one iteration per link of its longest chain.
    """
    from pathlib import Path

    from femgran.fv.solver import FRICTION_ITERATIONS, FRICTION_TOL, friction_iterations

    d = np.load(Path(__file__).parent / "data" / "friction_chain_0p25cm.npz")
    A = Tridiagonal(d["diag"], d["sup"])
    tol = FRICTION_TOL * 1e-3  # numerics.fv.tol_velocity = 1 mm/s
    qp = dict(x0=d["x0"], grad_tol=tol)
    short = solve_box_qp(A, d["b"], -d["bound"], d["bound"], max_iterations=FRICTION_ITERATIONS,
                         **qp)
    assert not short.converged and short.kkt_error > 1e-6
    grid = Grid.for_channel(0.8, 0.4, 0.0025)
    assert grid.ny + 1 == d["b"].size
    res = solve_box_qp(A, d["b"], -d["bound"], d["bound"],
                       max_iterations=friction_iterations(grid), **qp)
    assert res.converged and res.iterations > FRICTION_ITERATIONS  # measured: 59
    grad = A @ res.x + d["b"]
    free = np.abs(res.x) < d["bound"] * (1 - 1e-12)
    assert np.abs(grad[free]).max() <= tol
