"""The discrete facts the RTCF1/DQ0 scheme rests on (femgran.fem.terms), checked on a small
quadrilateral channel: flux dofs, lumped mass, facet probes, the divergence, the packing
operator L = B_ω D Bᵀ and the momentum transport's consistency."""

import femgran  # noqa: F401  (imports dolfinx_solver, which must precede dolfinx)

# isort: split

import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl
from dolfinx import fem

from femgran import scenes
from femgran.fem import terms
from femgran.fem.solver import FEMSolver


@pytest.fixture(scope="module")
def sol():
    """A half-filled 0.1 m × 0.06 m box with 1 cm cells (the column covers x < 0.05 m)."""
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=false",
                            "physics.friction=false", "initial.x0=0.05", "initial.h0=0.03",
                            "geometry.length=0.1", "geometry.height=0.06",
                            "numerics.fem.h=0.01"])
    return FEMSolver(s)


def dense(mat):
    from petsc4py import PETSc

    mat.assemble()
    return mat.convert("dense", PETSc.Mat()).getDenseArray()  # a copy: convert() is in place


def test_divergence_has_unit_flux_entries(sol):
    B = dense(sol.B)
    assert set(np.unique(np.round(B, 12))) == {-1.0, 0.0, 1.0}
    inner = sol.inner > 0
    # every inner facet leaves one cell and enters another, walls bound one cell
    col_sums = B.sum(axis=0)
    np.testing.assert_allclose(col_sums[inner], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(B[:, inner]).sum(axis=0), 2.0, rtol=1e-12)
    np.testing.assert_allclose(np.abs(B[:, ~inner]).sum(axis=0), 1.0, rtol=1e-12)


def test_vertex_quadrature_lumps_the_rt_mass(sol):
    """Diagonal to round-off, M_ee = ΔV_e/|e|² (1 inside, ½ on walls for square cells)."""
    u, v = ufl.TrialFunction(sol.V), ufl.TestFunction(sol.V)
    M = dense(dolfinx.fem.petsc.assemble_matrix(fem.form(ufl.inner(u, v) * sol.m.dx_vertex)))
    off = M - np.diag(np.diag(M))
    assert np.abs(off).max() < 1e-9 * np.abs(np.diag(M)).max()
    np.testing.assert_allclose(sol.mass_geometric[sol.inner > 0], 1.0, rtol=1e-9)
    np.testing.assert_allclose(sol.mass_geometric[sol.inner == 0], 0.5, rtol=1e-9)
    np.testing.assert_allclose(sol.length, 0.01, rtol=1e-9)


def test_facet_probe_reads_the_cells_on_either_side(sol):
    c_from, c_to = sol._c_sides
    inner = sol.inner > 0
    # fractions are 0 or c*: each inner facet sees two of those, walls their one cell twice
    assert set(np.round(np.r_[c_from, c_to] / sol.c_star, 12)) <= {0.0, 1.0}
    np.testing.assert_array_equal(c_from[~inner], c_to[~inner])
    # the column's inner facets: 3 rows × 4 vertical + 2 horizontal × 5 columns = 22
    both_full = inner & (c_from > 1e-12) & (c_to > 1e-12)  # (round-off: 1e-29)
    assert both_full.sum() == 3 * 4 + 2 * 5


def test_packing_operator_is_weighted_divergence_of_the_correction(sol):
    """With all donor weights one, L p = (Δt/|K|) B (D ⊙ Bᵀ p) for any p."""
    from dolfinx import fem as dfem

    V, Q = sol.V, sol.Q
    full = dfem.Function(Q)
    full.x.array[:] = sol.c_star  # every cell packed: ω = 1 on both sides of every facet
    n = ufl.FacetNormal(sol.mesh)
    weights = terms.side_weights(full, sol.u_k, n, sol.c_star, 0.99)
    D = dfem.Function(V)
    rng = np.random.default_rng(1)
    D.x.array[:] = rng.uniform(0.5, 2.0, D.x.array.size) * sol.inner
    pp, q = ufl.TrialFunction(Q), ufl.TestFunction(Q)
    L = dense(dolfinx.fem.petsc.assemble_matrix(dfem.form(
        terms.packing_operator(pp, q, D, weights, sol.scale, n, sol.m))))
    B = dense(sol.B)
    p = rng.uniform(0.0, 1.0, B.shape[0])
    expect = sol.scale.x.array * (B @ (D.x.array * (B.T @ p)))
    np.testing.assert_allclose(L @ p, expect, rtol=1e-12, atol=1e-14 * np.abs(expect).max())


def test_momentum_transport_keeps_a_uniform_flow(sol):
    """a_P u_P − Σ a_nb u_nb = 0 for u uniform, whatever the mass fluxes (consistency)."""
    rng = np.random.default_rng(2)
    G = fem.Function(sol.V)
    G.x.array[:] = rng.normal(size=G.x.array.size) * sol.inner
    sol.G.x.array[:] = G.x.array
    sol.g_centre.interpolate(sol.G)
    sol.g_vertex.x.array[:] = sol._assemble(sol.f_g_vertex) / sol._lumped_p1
    A = dolfinx.fem.petsc.assemble_matrix(sol.f_momentum)
    A.assemble()
    uniform = fem.Function(sol.V)
    uniform.interpolate(lambda x: np.vstack([np.full_like(x[0], 0.7), np.full_like(x[0], -0.3)]))
    # rows of facets away from the walls: every neighbour is an unknown with the same value
    Au = dense(A) @ uniform.x.array
    far = _away_from_walls(sol)
    assert far.sum() > 20
    np.testing.assert_allclose(Au[far], 0.0, atol=1e-12 * np.abs(dense(A)).max())
    # in velocity signs (dofs oriented along +x, +y) the inflow coefficients enter with a minus:
    # an M-matrix
    ex, ey = fem.Function(sol.V), fem.Function(sol.V)
    ex.interpolate(lambda x: np.vstack([np.ones_like(x[0]), np.zeros_like(x[0])]))
    ey.interpolate(lambda x: np.vstack([np.zeros_like(x[0]), np.ones_like(x[0])]))
    sign = np.sign(ex.x.array + ey.x.array)
    Ad = sign[:, None] * dense(A) * sign[None, :]
    off = Ad - np.diag(np.diag(Ad))
    assert np.all(off <= 1e-10 * np.abs(Ad).max())
    assert np.diag(Ad).min() >= -1e-10 * np.abs(Ad).max(), np.diag(Ad).min()


def _away_from_walls(sol):
    """Facets whose midpoints lie more than 1.5 cells from every wall."""
    import dolfinx.mesh

    msh = sol.mesh
    msh.topology.create_connectivity(2, 1)
    c2f = msh.topology.connectivity(2, 1)
    n_local = sol.V.dofmap.index_map.size_local + sol.V.dofmap.index_map.num_ghosts
    dof_facet = np.zeros(n_local, dtype=np.int32)
    for cell in range(msh.topology.index_map(2).size_local):
        dof_facet[sol.V.dofmap.cell_dofs(cell)] = c2f.links(cell)
    mid = dolfinx.mesh.compute_midpoints(msh, 1, dof_facet)
    h = 0.01
    return ((mid[:, 0] > 1.5 * h) & (mid[:, 0] < 0.1 - 1.5 * h)
            & (mid[:, 1] > 1.5 * h) & (mid[:, 1] < 0.06 - 1.5 * h))
