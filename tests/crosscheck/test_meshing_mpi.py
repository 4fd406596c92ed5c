"""Channel meshes built on 2 MPI ranks equal the serial ones (counts, area, wall lengths)."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import textwrap
from dataclasses import asdict
from pathlib import Path

import femgran  # noqa: F401  (imports dolfinx_solver, which must precede dolfinx)

# isort: split

import dolfinx
import dolfinx.io
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from femgran import meshing
from femgran.meshing import TAGS, ChannelSpec

ROOT = Path(__file__).resolve().parents[2]
MPIEXEC = Path(sys.executable).parent / "mpiexec"

SPECS = {
    "quad-flat": ChannelSpec(0.3, 0.1, 0.01, "quad"),
    "tri-10deg": ChannelSpec(0.3, 0.1, 0.01, "tri", slope=10.0, slope_length=0.1),
    "quad-30deg": ChannelSpec(0.3, 0.1, 0.01, "quad", slope=30.0, slope_length=0.1),
    "unstructured-30deg": ChannelSpec(
        0.3,
        0.1,
        0.01,
        "unstructured",
        slope=30.0,
        slope_length=0.1,
        refine=2.0,
        column_x0=0.05,
        column_h0=0.05,
    ),
}


def measure(meshdata) -> dict:
    """Global cell count, area, wall lengths and report of a mesh (collective)."""
    mesh = meshdata.mesh
    one = fem.Constant(mesh, dolfinx.default_scalar_type(1.0))
    dx = ufl.Measure("dx", domain=mesh, subdomain_data=meshdata.cell_tags)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=meshdata.facet_tags)

    def total(form):
        return mesh.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)

    report = meshing.mesh_report(mesh)
    return {
        "cells": mesh.topology.index_map(2).size_global,
        "area": total(one * dx(meshing.CELL_TAG)),
        "lengths": {name: total(one * ds(tag)) for name, tag in TAGS.items()},
        "report": {k: v for k, v in report.items() if not isinstance(v, str)},
        "owned_cells": mesh.comm.allgather(mesh.topology.index_map(2).size_local),
    }


# The MPI side measures with the very same function, pasted into its script.
SCRIPT = (
    textwrap.dedent(
        """
    import json, sys
    from pathlib import Path

    import femgran
    from mpi4py import MPI
    import dolfinx, ufl
    from dolfinx import fem
    from femgran import meshing
    from femgran.meshing import TAGS, ChannelSpec
    """
    )
    + inspect.getsource(measure)
    + textwrap.dedent(
        """
    specs = json.loads(sys.argv[1])
    out = Path(sys.argv[2])
    results = {}
    for key, fields in specs.items():
        meshdata = meshing.create_mesh(ChannelSpec(**fields), MPI.COMM_WORLD)
        results[key] = measure(meshdata)
        meshing.write_mesh(meshdata, out / key)
    # A gmsh-side failure on rank 0 (here: the .msh folder is a file) must reach every rank
    # as an exception rather than leave rank 1 waiting in model_to_mesh.
    blocker = out / "not_a_folder"
    if MPI.COMM_WORLD.rank == 0:
        blocker.write_text("")
    MPI.COMM_WORLD.barrier()
    try:
        meshing.create_mesh(ChannelSpec(**specs["quad-flat"]), MPI.COMM_WORLD,
                            msh_path=blocker / "channel.msh")
        failure = None
    except Exception as exc:
        failure = type(exc).__name__
    results["failure"] = MPI.COMM_WORLD.allgather(failure)
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(results))
    """
    )
)


@pytest.mark.mpi
def test_two_ranks_build_the_serial_meshes(tmp_path):
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    script = tmp_path / "mesh_on_two_ranks.py"
    script.write_text(SCRIPT)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(
            p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p
        ),
    }
    specs = json.dumps({key: asdict(spec) for key, spec in SPECS.items()})
    done = subprocess.run(
        [str(MPIEXEC), "-n", "2", sys.executable, str(script), specs, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    parallel = json.loads(done.stdout)  # gmsh printed nothing, so stdout is the JSON alone

    # Rank 0 re-raises its own error, rank 1 a RuntimeError carrying its text.
    assert parallel.pop("failure") == ["FileExistsError", "RuntimeError"]
    for key, spec in SPECS.items():
        serial = measure(meshing.create_mesh(spec, MPI.COMM_SELF))
        got = parallel[key]
        assert len(got["owned_cells"]) == 2 and min(got["owned_cells"]) > 0, key
        assert sum(got["owned_cells"]) == got["cells"] == serial["cells"], key
        assert got["area"] == pytest.approx(serial["area"], rel=1e-12), key
        assert got["area"] == pytest.approx(meshing.channel_area(spec), rel=1e-10), key
        for name in TAGS:
            assert got["lengths"][name] == pytest.approx(
                serial["lengths"][name], rel=1e-12, abs=1e-15
            ), (key, name)
        for name, value in serial["report"].items():
            assert got["report"][name] == pytest.approx(value, rel=1e-12), (key, name)

        # The XDMF written by 2 ranks reads back whole in serial.
        with dolfinx.io.XDMFFile(MPI.COMM_SELF, tmp_path / f"{key}.xdmf", "r") as xdmf:
            mesh = xdmf.read_mesh(name="mesh")
            mesh.topology.create_connectivity(1, 2)
            facet_tags = xdmf.read_meshtags(mesh, name="facet_tags")
            mesh.topology.create_connectivity(2, 2)
            cell_tags = xdmf.read_meshtags(mesh, name="cell_tags")
        back = measure(
            type("Back", (), {"mesh": mesh, "facet_tags": facet_tags, "cell_tags": cell_tags})
        )
        assert back["cells"] == serial["cells"], key
        assert back["area"] == pytest.approx(serial["area"], rel=1e-12), key
        for name in TAGS:
            assert back["lengths"][name] == pytest.approx(
                serial["lengths"][name], rel=1e-12, abs=1e-15
            ), (key, name)
