"""The FEM backend on 2 MPI ranks gives the serial answer (issue 4, rung 9, and DESIGN.md §8):
masses, front position, largest and corner pressure and kinetic energy to 1e-8 relative, on
the resting layer, on a short frictionless dam break, on one with Coulomb friction and on one
whose steps are halved (Courant)."""

import sys
import textwrap

import pytest
from _ranks import MPIEXEC, run_on_ranks

SCRIPT = textwrap.dedent(
    """
    import json, sys

    import femgran
    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    DRY = ["physics.fluid=none", "physics.collisions=false", "physics.friction=false",
           "numerics.fem.h=0.01", "numerics.fem.dt=0.0025"]
    CASES = {
        "layer": (["initial.x0=0.3", "initial.h0=0.1", "geometry.length=0.3",
                   "geometry.height=0.2", "boundary.solid_wall=free-slip"], 200, 50),
        "dam": (["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8"], 40, 10),
        "dam-friction": (["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
                          "physics.friction=true"], 30, 10),
        # Δt = 20 ms, beyond the transport limit at 1 cm: steps are halved (Courant)
        "dam-halved": (["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
                        "physics.friction=true", "numerics.fem.dt=0.02"], 10, 5),
    }


    def measure(name):
        extra, steps, every = CASES[name]
        s = scenes.get("set1", DRY + extra)
        sol = FEMSolver(s, MPI.COMM_WORLD)
        rows = []
        for n in range(1, steps + 1):
            sol.step()
            if n % every == 0:
                x, h = sol.deposit_profile()
                p_max = sol.comm.allreduce(float(sol.p.x.array[: sol._nq].max()), op=MPI.MAX)
                rows.append({"t": sol.t, "mass": sol.masses()[0],
                             "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                             "p_max": p_max, "p_corner": sol.corner_pressure(),
                             "kinetic": sol.kinetic_energy(), "cells": sol.describe()["cells"]})
        return rows


    out = {name: measure(name) for name in CASES}
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(out))
    """
)


def _run(tmp_path, ranks):
    return run_on_ranks(tmp_path, SCRIPT, "fem_on_ranks.py", ranks)


@pytest.mark.mpi
def test_two_ranks_give_the_serial_answer(tmp_path):
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    serial = _run(tmp_path, 1)
    parallel = _run(tmp_path, 2)
    for case, rows in serial.items():
        assert len(parallel[case]) == len(rows)
        for a, b in zip(rows, parallel[case]):
            for key, value in a.items():
                assert b[key] == pytest.approx(value, rel=1e-8, abs=1e-12), (case, key, a["t"])
    # the resting layer is hydrostatic on both: ρ g (h0 − Δy/2) in the corner cell
    assert parallel["layer"][-1]["p_corner"] == pytest.approx(0.6 * 2500 * 9.81 * 0.095,
                                                              rel=1e-8)
