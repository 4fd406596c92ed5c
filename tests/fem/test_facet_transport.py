"""The predictor's transport operators assembled from facet arrays
(:mod:`femgran.fem.facet_transport`) are the ones their UFL forms define.

On quadrilaterals the solvers write the solids' transport ``f_momentum`` (upwind without
collisions, Patankar's hybrid coefficients with the collisional μ_c) and the fluid's
``f_momentum0`` (μ0 + μT, no-slip or free-slip walls) from facet arrays into ``A``/``A0``. After a
few steps of a dam break (moving, filling and empty cells) the two assemblies agree to round-off,
Dirichlet rows and columns included, serially and on 2 ranks (where the cells and facets on the
rank boundary add rows of ghost dofs); and short runs with either path give the same state.

Measured when these tests were written (2 cm cells, after 4 steps): the largest entry
difference 2.0e-16 to 4.8e-16 of the largest entry for every operator, serial and on 2 ranks;
after 20 steps with either assembly the solids' kinetic energy agrees to 3e-16, the fluid's to
3e-15, the corner pressure to 1.5e-14 (set 4; 7e-16 dry) and the front exactly.
"""

import textwrap

import numpy as np
import pytest
from _ranks import run_on_ranks

from femgran import scenes
from femgran.diagnostics import FRONT_THRESHOLD, front_position
from femgran.fem import facet_transport
from femgran.fem.solver import FEMSolver

SMALL = [
    "initial.aspect_ratio=2",
    "initial.x0=0.1",
    "geometry.length=0.4",
    "numerics.fem.h=0.02",
    "numerics.fem.dt=0.005",
]
SCENES = {
    "dry": ("set1", SMALL + ["physics.fluid=none", "physics.collisions=false"]),
    "collisions": ("set1", SMALL + ["physics.fluid=none", "physics.collisions=true"]),
    "water": ("set4", SMALL),  # k–ε with collisions, no-slip fluid walls
    "water-slip": ("set4", SMALL + ["boundary.fluid_wall=free-slip"]),
}

SCRIPT = textwrap.dedent(
    """
    from mpi4py import MPI
    import json
    import sys
    import dolfinx.fem.petsc
    import numpy as np
    from petsc4py import PETSc
    from femgran import scenes
    from femgran.fem.solver import FEMSolver

    name, overrides = sys.argv[1], sys.argv[2:]
    sol = FEMSolver(scenes.get(name, overrides))
    for _ in range(4):
        sol.step()
    comm = sol.comm

    def largest(mat):
        return comm.allreduce(np.max(np.abs(mat.getValuesCSR()[2]), initial=0.0), op=MPI.MAX)

    ops = [("A", sol.transport, sol.A, sol.f_momentum)]
    if sol.fluid is not None:
        ops.append(("A0", sol.fluid.transport0, sol.fluid.A0, sol.fluid.f_momentum0))
    out = {}
    for key, transport, mat, form in ops:
        transport.assemble(mat)
        ref = dolfinx.fem.petsc.assemble_matrix(form, bcs=[sol.bc])
        ref.assemble()
        top = largest(ref)
        ref.axpy(-1.0, mat, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        out[key] = largest(ref) / top
        ref.destroy()
    # the state is not trivial: moving solids (and fluid), a viscosity where there is one
    out["moving"] = comm.allreduce(int(np.sum(np.abs(sol.u.x.array[: sol._nv]) > 1e-9)),
                                   op=MPI.SUM)
    if sol.collisions is not None:
        out["mu_c"] = comm.allreduce(float(np.max(sol.collisions.viscosity.cell.x.array)),
                                     op=MPI.MAX)
    if sol.fluid is not None:
        out["fluid_moving"] = comm.allreduce(
            int(np.sum(np.abs(sol.fluid.u0.x.array[: sol._nv]) > 1e-9)), op=MPI.SUM)
        out["mu_t"] = comm.allreduce(float(np.max(sol.fluid.viscous.cell.x.array)), op=MPI.MAX)
        out["mu0"] = sol.fluid.mu0
    if comm.rank == 0:
        print(json.dumps(out))
    """
)


@pytest.mark.parametrize("ranks", [1, 2])
@pytest.mark.parametrize("kind", list(SCENES))
def test_the_facet_assembly_is_the_ufl_transport(tmp_path, kind, ranks):
    name, overrides = SCENES[kind]
    res = run_on_ranks(tmp_path, SCRIPT, "transport.py", ranks, args=[name, *overrides])
    assert res["moving"] > 50, res
    assert res["A"] < 1e-13, res
    if kind == "collisions":
        assert res["mu_c"] > 0.0, res
    if kind.startswith("water"):
        assert res["A0"] < 1e-13, res
        assert res["fluid_moving"] > 50 and res["mu_t"] > 2 * res["mu0"], res


def _state(sol, scene) -> np.ndarray:
    fluid = sol.fluid.kinetic_energy() if sol.fluid is not None else 0.0
    front = front_position(*sol.deposit_profile(), FRONT_THRESHOLD * scene.h0)
    return np.array([sol.kinetic_energy(), fluid, sol.corner_pressure(), front])


@pytest.mark.parametrize("kind", ["dry", "water"])
def test_a_short_run_is_the_same_with_either_assembly(monkeypatch, kind):
    name, overrides = SCENES[kind]
    scene = scenes.get(name, overrides)
    states = []
    for enabled in (True, False):
        monkeypatch.setattr(facet_transport, "ENABLED", enabled)
        sol = FEMSolver(scene)
        assert (sol.transport is not None) == enabled
        for _ in range(20):
            sol.step()
        states.append(_state(sol, scene))
    fast, ufl = states
    assert ufl[0] > 0.0 and ufl[2] > 0.0
    assert np.all(np.abs(fast - ufl) <= 1e-12 * np.abs(ufl)), (fast, ufl)
