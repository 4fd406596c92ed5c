"""The joint pressure problem assembled from facet arrays (:mod:`femgran.fem.joint`) is the one
its UFL forms define.

The fluid phases (one species: :class:`femgran.fem.fluid.FluidPhase`; several:
:class:`femgran.fem.species_fluid.MixtureFluid`) assemble the joint (fluid, packing) pressure
operator and right-hand side algebraically; the forms ``f_joint`` and ``f_joint_rhs`` stay their
definition. On random facet values of both signs in the state of a dam break in water (packed,
filling and empty cells) the two agree to round-off, serially and on 2 ranks (where the facets
on the rank boundary add rows of ghost cells).
"""

import textwrap

import pytest
from _ranks import run_on_ranks

SCRIPT = textwrap.dedent(
    """
    from mpi4py import MPI
    import json
    import sys
    import dolfinx
    import dolfinx.fem.petsc
    import numpy as np
    from femgran import scenes
    from femgran.fem.solver import FEMSolver

    small = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.4",
             "numerics.fem.h=0.02", "numerics.fem.dt=0.005", "physics.collisions=false"]
    binary = sys.argv[1] == "binary"
    if binary:  # A1.4 (two species) in laminar water
        scene = scenes.get("A1.4", small + ["physics.fluid=laminar", "fluid.density=1000",
                                            "fluid.viscosity=0.001", "numerics.fem.dt=0.002"])
    else:
        scene = scenes.get("set4", small)
    sol = FEMSolver(scene)
    fl = sol.fluid
    for _ in range(6):  # filling, packed and empty cells
        sol.step()
    directions = sol._uks if binary else [sol.u_k]
    fluxes = [fl.w_mix] + (sol._uhats if binary else [sol.u_hat])
    coef = [f for row in fl.coef for f in row] if binary else fl.coef
    rng = np.random.default_rng(7)
    worst = {"matrix": 0.0, "rhs": 0.0}
    signs = set()
    for trial in range(3):
        local = fl.w_mix.x.array.size
        # random facet values of both signs, none zero (a zero flux's donor is decided by
        # the fractions; the UFL form sees the round-off of the neighbouring basis functions)
        for f in (*directions, *fluxes, *coef):
            f.x.array[:] = rng.uniform(0.5, 1.5, local) * rng.choice([-1.0, 1.0], local)
            f.x.scatter_forward()
        ref = dolfinx.fem.petsc.assemble_matrix(fl.f_joint)
        ref.assemble()
        rows = fl._joint_rows()
        nb = fl.joint.nb
        K = np.array([fl.joint.facet_values(f.x.array) for f in coef]).reshape(nb, nb, -1)
        fl.joint.assemble_matrix(K, *rows)
        scale = ref.norm()
        ref.axpy(-1.0, fl.J)
        worst["matrix"] = max(worst["matrix"], ref.norm() / scale)
        ref.destroy()
        q = dolfinx.fem.assemble_vector(fl.f_joint_rhs)
        q.scatter_reverse(dolfinx.la.InsertMode.add)
        q_ref = q.array[: nb * sol._nq]
        err = np.max(np.abs(fl._joint_rhs(rows) - q_ref), initial=0.0)
        top = sol.comm.allreduce(np.max(np.abs(q_ref), initial=0.0), op=MPI.MAX)
        worst["rhs"] = max(worst["rhs"], sol.comm.allreduce(err, op=MPI.MAX) / top)
        signs |= set(np.unique(np.sign(fl.joint.facet_values(directions[0].x.array))).tolist())
    c = sum(f.x.array[: sol._nq] for f in (sol.cs if binary else [sol.c])) / sol.c_star
    kinds = [int(sol.comm.allreduce(int(np.sum(k)), op=MPI.SUM))
             for k in (c > 0.99, (c > 1e-3) & (c < 0.9), c == 0.0)]
    if sol.comm.rank == 0:
        print(json.dumps({**worst, "signs": sorted(signs), "kinds": kinds, "nb": nb}))
    """
)


@pytest.mark.parametrize("ranks", [1, 2])
@pytest.mark.parametrize("kind, nb", [("monodisperse", 2), ("binary", 3)])
def test_the_facet_assembly_is_the_ufl_joint_problem(tmp_path, kind, nb, ranks):
    res = run_on_ranks(tmp_path, SCRIPT, "joint.py", ranks, args=[kind])
    assert res["nb"] == nb and res["signs"] == [-1.0, 1.0] and min(res["kinds"]) > 0, res
    assert res["matrix"] < 1e-14, res
    assert res["rhs"] < 1e-14, res
