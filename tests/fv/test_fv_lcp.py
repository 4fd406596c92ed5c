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
