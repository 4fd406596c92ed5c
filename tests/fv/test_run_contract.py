"""The run contract (DESIGN.md §3): summary.json, timeseries.csv, ParaView and PNG files, status
and exit codes, and output kept when a run diverges."""

import csv
import json
import xml.etree.ElementTree as ET

import pytest

from femgran import scenes
from femgran.cli import main
from femgran.run import run

SMALL = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=1",
         "geometry.length=0.5", "numerics.fv.dx=0.02", "time.t_end=0.2",
         "time.output_interval=0.05", "output.profile_times=[0.1]"]

REQUIRED = ["backend", "scene", "status", "message", "cells", "dofs", "dt", "steps", "t_end",
            "wall_time_s", "x0", "h0", "aspect_ratio", "x_front_final", "runout",
            "front_speed_max", "time_to_rest", "h_e_over_h0", "froude", "mass_drift_rel",
            "c_overshoot_max", "species"]


@pytest.fixture(scope="module")
def completed(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    code = main(["run", "set1", "--backend", "fv", *sum((["--set", s] for s in SMALL), []),
                 "--out", str(out), "--no-progress"])
    return code, out


def test_completed_run_writes_the_contract_files(completed):
    code, out = completed
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in REQUIRED:
        assert key in summary, key
    assert summary["status"] == "completed" and summary["backend"] == "fv"
    assert summary["froude"] is None  # no fluid
    assert summary["t_end"] == pytest.approx(0.2)
    assert summary["x0"] == 0.1 and summary["h0"] == pytest.approx(0.1)
    assert summary["mass_drift_rel"] < 1e-12
    assert summary["species"][0]["name"] == "beads-3mm"
    assert summary["x_front_final"] > 0.1  # the column spread
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5  # t = 0, 0.05, ..., 0.2
    for col in ("t", "x_front", "max_speed", "kinetic_energy", "mass_drift", "c_overshoot",
                "wall_height", "p_corner", "mass_beads-3mm"):
        assert col in rows[0]
    assert 0.1 <= float(rows[0]["x_front"]) <= 0.1 + 0.02 / 2  # a sharp edge: half a cell
    with open(out / "profiles.csv") as fh:
        prof = list(csv.DictReader(fh))
    assert {r["t"] for r in prof} == {"0.1"}
    pvd = ET.parse(out / "fields.pvd").getroot()
    files = [d.get("file") for d in pvd.iter("DataSet")]
    assert len(files) == 5 and all((out / f).is_file() for f in files)
    for png in ("front.png", "deposit.png", "state.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert (out / "scene.toml").is_file()


def test_paraview_files_hold_the_fields(completed):
    import pyvista

    _, out = completed
    img = pyvista.read(str(out / "fields" / "fields_00000.vti"))
    for name in ("c", "p_solid", "u_solid", "speed_solid"):
        assert name in img.cell_data
    assert img.cell_data["c"].max() == pytest.approx(0.6)


def test_diverging_run_stops_with_message_and_keeps_output(tmp_path, capsys):
    bad = SMALL + ["physics.friction=false", "numerics.fv.dt=0.04", "time.output_interval=0.04",
                   "time.t_end=0.4", "numerics.fv.max_halvings=0"]
    code = main(["run", "set1", "--backend", "fv", *sum((["--set", s] for s in bad), []),
                 "--out", str(tmp_path), "--no-progress"])
    assert code == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "diverged"
    assert "step" in summary["message"] and "t = " in summary["message"]
    assert (tmp_path / "timeseries.csv").is_file() and (tmp_path / "fields.pvd").is_file()
    assert "diverged" in capsys.readouterr().out


def test_run_stops_early_at_rest():
    s = scenes.get("set1", SMALL + ["time.t_end=3.0", "time.output_interval=0.05"])
    res = run(s, backend="fv")
    assert res.status == "completed"
    assert res.summary["time_to_rest"] is not None
    assert res.summary["t_end"] < 3.0


def test_unknown_backend_is_a_clear_error():
    from femgran.scene import SceneError

    with pytest.raises(SceneError, match="--backend: must be one of"):
        run(scenes.get("set1", SMALL), backend="spectral")
