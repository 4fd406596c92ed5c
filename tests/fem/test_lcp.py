"""The bounded linear VI of the FEM backend (femgran.fem.lcp.BoundedVI) on a friction chain.

A chain of links between two walls, A = C M⁻¹ Cᵀ (plus the friction's relative shift) for the
floor masses of a trace species (A_ii = 2e9 m/s per N s/m), as in dry A1.4 (a = 6, 1 cm) at
step 50, where the interaction impulses of the fines failed: links whose bounds, 6e-17 N s/m,
lie below SNES VI's zero tolerance (1e-16) started at λ = 0 and stayed there, SNES reporting
convergence with a natural residual of 2e9 · 6e-17 = 1.2e-7 m/s above the tolerance (1e-7 m/s).
The answer is checked against the FV's primal–dual active set solve of the same QP.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from _ranks import run_on_ranks
from mpi4py import MPI
from petsc4py import PETSc

from femgran.fem.friction import SHIFT
from femgran.fem.lcp import BoundedVI
from femgran.fem.solver import FRICTION_TOL, TOL_VELOCITY
from femgran.fv.lcp import solve_box_qp

TOL = FRICTION_TOL * TOL_VELOCITY  # the friction VI's tolerance (m/s)


def chain(n_dofs: int, minv: float) -> sp.csr_matrix:
    """C M⁻¹ Cᵀ (1 + SHIFT on the diagonal) of n_dofs + 1 links between two walls."""
    C = sp.diags([np.ones(n_dofs), -np.ones(n_dofs)], [0, -1], shape=(n_dofs + 1, n_dofs))
    A = (C @ sp.diags(np.full(n_dofs, minv)) @ C.T).tocsr()
    return (A + SHIFT * sp.diags(A.diagonal())).tocsr()


def solve(A: sp.csr_matrix, q, lower, upper, x0):
    n = A.shape[0]
    mat = PETSc.Mat().createAIJ((n, n), csr=(A.indptr, A.indices, A.data), comm=MPI.COMM_SELF)
    mat.assemble()
    vi = BoundedVI(mat, "test_lcp_", {}, tol=TOL, natural_stop=True)  # as the friction's
    vi.q.setArray(q)
    x = x0.copy()
    res = vi.solve(x, lower, upper)
    vi.destroy()
    mat.destroy()
    return x, res


def test_bounds_below_the_zero_tolerance_are_reached():
    A = chain(8, 1.0e9)
    rng = np.random.default_rng(6)
    q = rng.uniform(-0.1, 0.1, A.shape[0])  # relative link velocities before friction (m/s)
    bound = np.full(A.shape[0], 6.0e-17)  # a trace: c̄ ~ 1e-12 at the links
    bound[[2, 3, 6]] = 1.0e-9  # links the impulses can hold (sticking)
    x, res = solve(A, q, -bound, bound, np.zeros_like(q))
    assert res.converged, res
    ref = solve_box_qp(A, q, -bound, bound, tridiagonal=True, grad_tol=TOL)
    assert ref.converged
    assert np.allclose(x, ref.x, rtol=1e-9, atol=1e-9 * 6.0e-17)
    # the trace links slide at their bound, against their relative velocity
    trace = bound < 1e-16
    F = A @ x + q
    assert np.all(np.abs(x[trace]) == 6.0e-17)
    assert np.all(np.sign(x[trace]) == -np.sign(F[trace]))


def laplacian(n: int) -> sp.csr_matrix:
    """The 5-point Laplacian of an n × n grid plus a unit diagonal: an M-matrix."""
    one = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    eye = sp.identity(n)
    return (sp.kron(one, eye) + sp.kron(eye, one) + sp.identity(n * n)).tocsr()


def test_the_cached_newton_is_snes_vinewtonrsls_and_keeps_its_factorization():
    """Packing-like LCPs p >= 0 ⊥ A p + q >= 0: the reduced-space Newton with the cached
    reduced system gives SNES's answer in as many iterations; a warm start whose active set
    stays reuses the factorization, new values of A with the same set refactor numerically
    only, and a new active set builds a new reduced system."""
    A = laplacian(12)
    n = A.shape[0]
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.0, 1.0, n)
    lower, upper = np.zeros(n), np.full(n, PETSc.INFINITY)
    mats = [PETSc.Mat().createAIJ((n, n), csr=(A.indptr, A.indices, A.data),
                                  comm=MPI.COMM_SELF) for _ in range(2)]
    vis = [BoundedVI(m, f"test_cached_{k}_", {}, tol=1e-12, cached=bool(k))
           for k, m in enumerate(mats)]
    xs = [np.zeros(n), np.zeros(n)]

    def both(q, scale=1.0):
        out = []
        for m, vi, x in zip(mats, vis, xs):
            m.zeroEntries()
            m.setValuesCSR(A.indptr, A.indices, scale * A.data)
            m.assemble()
            vi.q.setArray(q)
            out.append(vi.solve(x, lower, upper))
        np.testing.assert_allclose(xs[1], xs[0], rtol=0, atol=1e-13 * np.abs(xs[0]).max())
        assert out[0].converged and out[1].converged
        assert out[1].iterations == out[0].iterations
        return dict(vis[1].factorizations)

    counts = both(q)
    assert counts["pattern"] >= 2 and (xs[1] == 0).any() and (xs[1] > 0).any()
    # A refilled with the same values (its state rises: a numeric refactorization) and a warm
    # start with a slightly other q: the active set stays
    after = both(q * (1 + 1e-9))
    assert after["pattern"] == counts["pattern"] and after["values"] > counts["values"]
    # new values, same active set: numeric refactorization only
    again = both(2 * q, scale=2.0)
    assert again["pattern"] == counts["pattern"] and again["values"] > after["values"]
    # an unchanged A and a warm start: the factorization is reused
    for m, vi, x in zip(mats, vis, xs):
        vi.q.setArray(2 * q * (1 + 1e-9))
        vi.solve(x, lower, upper)
    assert vis[1].factorizations["reused"] > again["reused"]
    np.testing.assert_allclose(xs[1], xs[0], rtol=0, atol=1e-13 * np.abs(xs[0]).max())
    for obj in vis + mats:
        obj.destroy()


PIVOT_SCRIPT = '''
import json
import sys
import numpy as np
from mpi4py import MPI
from petsc4py import PETSc
from femgran.fem.lcp import BoundedVI

n = 8
A = PETSc.Mat().createAIJ((n, n), nnz=(n, n), comm=MPI.COMM_WORLD)
A.setUp()
start, end = A.getOwnershipRange()


def fill(zero_pivot):
    """2 I, or with the block [[0, 1], [1, 0]] in rows 0–1: a zero pivot for an LU that does
    not pivot, in every ordering."""
    A.zeroEntries()
    for i in range(start, end):
        for j in range(n):
            v = 2.0 if i == j else 0.0
            if zero_pivot and i < 2 and j < 2:
                v = 0.0 if i == j else 1.0
            A.setValue(i, j, v)
    A.assemble()


vi = BoundedVI(A, "pivot_", {}, tol=1e-10, cached=sys.argv[1] == "cached")
m = end - start
free = np.full(m, -PETSc.INFINITY), np.full(m, PETSc.INFINITY)
reasons = []
for zero_pivot in (False, True, False):
    fill(zero_pivot)
    vi.q.setArray(np.ones(m))
    x = np.zeros(m)
    res = vi.solve(x, *free)
    gathered = MPI.COMM_WORLD.allgather(x)
    reasons.append([int(res.reason), bool(res.converged), np.concatenate(gathered).tolist()])
if MPI.COMM_WORLD.rank == 0:
    print(json.dumps(reasons))
'''


@pytest.mark.parametrize("newton", ["snes", "cached"])
@pytest.mark.parametrize("ranks", [1, 2])
def test_a_failed_factorization_does_not_fail_the_next_solves(tmp_path, ranks, newton):
    """A zero pivot fails that solve (for the caller's pivoting fallback) and no later one: on 2
    ranks PCREDUNDANT kept the failure and every later solve of the same SNES failed, regular
    systems too (before the SNES was rebuilt after a failure; thesis set 1 on 2 ranks fell back
    to MUMPS in every joint pressure solve from t = 0.89 s)."""
    first, failed, after = run_on_ranks(tmp_path, PIVOT_SCRIPT, "pivot.py", ranks,
                                        args=(newton,))
    assert first[1] and after[1]
    assert failed[0] == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and not failed[1]
    np.testing.assert_allclose(after[2], -0.5, rtol=1e-14)  # 2 x + 1 = 0
