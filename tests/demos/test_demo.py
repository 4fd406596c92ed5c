"""``femgran demo``, run tiny: the default scene's initial state in ParaView files, a PNG and JSON.

At h = 0.05 m the cells align with the set-1 column (x0 = 0.1 m = 2 cells, h0 = 0.3 m = 6
cells), so the DG0 solid volume is exactly x0 h0 c = 0.1 × 0.3 × 0.6 = 0.018 m² (per metre).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import femgran  # noqa: F401  (imports dolfinx_solver, which must precede dolfinx)

# isort: split

import dolfinx.io
import numpy as np
import pytest
from mpi4py import MPI

from femgran.cli import main

ROOT = Path(__file__).resolve().parents[2]
MPIEXEC = Path(sys.executable).parent / "mpiexec"
ARGS = ["demo", "--initial-only", "--set", "numerics.fem.h=0.05"]
X0, H0, C = 0.1, 0.3, 0.6
L, H, DX = 1.5, 0.6, 0.05
SOLID_VOLUME = X0 * H0 * C
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FILES = ("initial.xdmf", "initial.h5", "initial.bp", "initial.png", "summary.json")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """Run the demo in this process once; the folder and what it printed."""
    out = tmp_path_factory.mktemp("demo")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main([*ARGS, "--out", str(out)])
    assert code == 0
    return out, printed.getvalue()


def test_demo_writes_its_files_and_says_where(demo):
    out, printed = demo
    for name in FILES:
        assert (out / name).exists(), name
    assert (out / "initial.h5").stat().st_size > 0
    assert (out / "initial.bp").is_dir() and (out / "initial.bp" / "md.idx").is_file()
    lines = printed.splitlines()
    assert lines[0].startswith("# set1: ")
    for label, name in (("xdmf", "initial.xdmf"), ("vtx", "initial.bp"), ("png", "initial.png"),
                        ("summary", "summary.json")):
        assert f"{label:<10} {out / name}" in lines


def test_summary_holds_the_column_volume_exactly(demo):
    out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"] == "set1" and summary["aspect_ratio"] == 3.0
    assert (summary["x0"], summary["h0"]) == (X0, pytest.approx(H0))
    assert summary["mesh"]["cells"] == round(L / DX) * round(H / DX) == 360
    assert summary["mesh"]["area"] == pytest.approx(L * H, rel=1e-12)
    (volume,) = summary["solid_volume_per_species_m2"]
    assert volume == pytest.approx(SOLID_VOLUME, rel=1e-12)
    assert summary["expected_solid_volume_m2"] == pytest.approx(SOLID_VOLUME, rel=1e-15)


def test_png_is_a_picture_of_the_column(demo):
    from PIL import Image

    path = demo[0] / "initial.png"
    assert path.read_bytes()[:8] == PNG_SIGNATURE and path.stat().st_size > 0
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    h, w, _ = rgb.shape
    assert w > h > 100
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 10  # not one flat colour
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    # viridis over [0, c]: the packed column is yellow, the empty channel dark purple
    packed = (r > 120) & (g > 100) & (b < 100)
    empty = (r < 100) & (g < 40) & (b > 20) & (b < 120)
    # the channel: the rows that are mostly empty channel (not the colour bar or the title)
    rows = empty.sum(axis=1) > 0.5 * w
    assert rows.sum() > 0.5 * h
    packed, empty = packed[rows], empty[rows]
    assert packed.sum() > 0 and empty.sum() > 0
    # the column covers x0 h0 / (L H) = 1/30 of the channel in the picture too
    assert packed.sum() / (packed.sum() + empty.sum()) == pytest.approx(X0 * H0 / (L * H), rel=0.2)
    # and stands at the left wall, x0 / L = 1/15 of the channel's width, in its lower half h0/H
    cols = np.nonzero(empty.any(axis=0))[0]
    left, width = cols.min(), cols.max() - cols.min()
    cols_packed = np.nonzero(packed.any(axis=0))[0]
    assert cols_packed.min() - left < 0.01 * width
    assert (cols_packed.max() - left) / width == pytest.approx(X0 / L, rel=0.2)
    rows_packed = np.nonzero(packed.any(axis=1))[0]
    assert rows_packed.max() == pytest.approx(packed.shape[0] - 1, abs=0.02 * packed.shape[0])
    assert rows_packed.size / packed.shape[0] == pytest.approx(H0 / H, rel=0.1)


def test_xdmf_reads_back_with_dolfinx(demo):
    path = demo[0] / "initial.xdmf"
    grids = [g.get("Name") for g in ET.parse(path).getroot().find("Domain")]
    assert grids == ["mesh", "facet_tags", "c_beads-3mm", "c_solids"]
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, path, "r") as xdmf:
        mesh = xdmf.read_mesh(name="mesh")
        mesh.topology.create_connectivity(1, 2)
        tags = xdmf.read_meshtags(mesh, name="facet_tags")
    assert mesh.topology.index_map(2).size_global == 360
    counts = Counter(int(v) for v in tags.values)
    assert counts == {1: 30, 2: 12, 3: 30, 4: 12}  # bottom, right, top, left


VTK_READ = """
import json, sys
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet
from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

reader = vtkXdmfReader()
reader.SetFileName(sys.argv[1])
reader.Update()
blocks = reader.GetOutputDataObject(0)
out = {}
for i in range(blocks.GetNumberOfBlocks()):
    name = blocks.GetMetaData(i).Get(vtkCompositeDataSet.NAME())
    data = blocks.GetBlock(i).GetCellData().GetArray(name)
    out[name] = [] if data is None else vtk_to_numpy(data).astype(float).ravel().tolist()
print(json.dumps(out))
"""


def test_xdmf_opens_in_vtk_xdmf_reader_with_the_column(demo):
    """ParaView's "XDMF Reader" (vtkXdmfReader) crashed on DOLFINx's xi:include of the mesh."""
    pytest.importorskip("vtkmodules.vtkIOXdmf2")
    path = demo[0] / "initial.xdmf"
    assert "xi:include" not in path.read_text()
    # in a child process: a reader crash must fail this test, not kill the test run
    done = subprocess.run(
        [sys.executable, "-c", VTK_READ, str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, f"vtkXdmfReader exited {done.returncode}: {done.stderr[-2000:]}"
    fields = json.loads(done.stdout)
    c = np.array(fields["c_solids"])
    np.testing.assert_array_equal(c, fields["c_beads-3mm"])
    # vtkXdmfReader reads the doubles as float32 (the XDMF default precision)
    assert c.size == 360 and np.isclose(c, C, rtol=1e-6).sum() == 2 * 6 and (c == 0).sum() == 348
    assert c.sum() * DX * DX == pytest.approx(SOLID_VOLUME, rel=1e-6)
    assert Counter(fields["facet_tags"]) == {1: 30, 2: 12, 3: 30, 4: 12}


@pytest.mark.mpi
def test_demo_on_two_ranks(tmp_path, demo):
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
    }
    out = tmp_path / "demo-mpi"
    done = subprocess.run(
        [str(MPIEXEC), "-n", "2", sys.executable, "-m", "femgran.cli", *ARGS, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    for name in FILES:
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    (volume,) = summary["solid_volume_per_species_m2"]
    assert volume == pytest.approx(SOLID_VOLUME, rel=1e-12)
    assert summary["mesh"]["cells"] == 360
    # only rank 0 prints: the serial run's lines, each once (paths aside)
    lines = done.stdout.splitlines()
    serial = [line.replace(str(demo[0]), str(out)) for line in demo[1].splitlines()]
    assert lines == serial
    assert max(Counter(lines).values()) == 1
    # the XDMF the two ranks wrote reads back whole in serial
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, out / "initial.xdmf", "r") as xdmf:
        mesh = xdmf.read_mesh(name="mesh")
    assert mesh.topology.index_map(2).size_global == 360
    assert (out / "initial.png").read_bytes()[:8] == PNG_SIGNATURE


@pytest.mark.parametrize(
    ("backend_args", "backend", "series"),
    [([], "fem", "fields.bp"), (["--backend", "fv"], "fv", "fields")],
    ids=["default-fem", "fv"],
)
def test_demo_runs_the_collapse_after_the_initial_state(tmp_path, backend_args, backend, series):
    """``femgran demo`` without ``--initial-only``: the collapse runs and writes the run contract.

    The FEM backend by default, the FV reference with ``--backend fv``. Tiny (5 cm cells, 0.3 s)
    so the test is quick; ``make demo`` runs the same to rest at 2 cm.
    """
    out = tmp_path / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["demo", *backend_args, "--set", "numerics.fem.h=0.05", "--set",
                     "numerics.fem.dt=0.01", "--set", "numerics.fv.dx=0.05", "--set",
                     "numerics.fv.dt=0.01", "--set", "time.t_end=0.3", "--out", str(out)])
    assert code == 0
    for name in FILES:
        assert (out / name).exists(), name
    run_dir = out / "collapse"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["backend"] == backend and summary["status"] == "completed"
    assert summary["dt"] == pytest.approx(0.01)
    assert summary["t_end"] == pytest.approx(0.3)
    assert summary["x_front_final"] > X0  # the column has begun to spread
    assert abs(summary["mass_drift_rel"]) < 1e-12
    for name in ("timeseries.csv", series, "fields.pvd", "collapse.pvsm", "front.png",
                 "deposit.png", "state.png"):
        assert (run_dir / name).exists(), name
    assert f"wrote {run_dir}" in printed.getvalue()


def test_demo_refuses_the_serial_fv_backend_under_mpi(tmp_path):
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
    }
    done = subprocess.run(
        [str(MPIEXEC), "-n", "2", sys.executable, "-m", "femgran.cli", "demo", "--backend", "fv",
         "--out", str(tmp_path / "d")],
        capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path,
    )
    assert done.returncode == 2
    assert "the fv backend is serial" in done.stderr
    assert not (tmp_path / "d").exists()  # refused before anything is written


def test_demo_refuses_what_the_backend_does_not_model_before_writing(tmp_path):
    out = tmp_path / "d"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        # set1 has collisions and k–ε air, which the fem backend's tensor form does not model
        code = main(["demo", "--backend", "fem", "--set", "physics.coulomb=tensor", "--set",
                     "numerics.fem.friction=regularised", "--out", str(out)])
    assert code == 2
    assert "physics.collisions" in err.getvalue() and "physics.fluid" in err.getvalue()
    assert not out.exists()
