"""The ``femgran`` command line: list | show | validate | mesh, in-process and as a console entry.

Every command validates its scene first; invalid input exits 2 with path-named messages on
stderr, before any mesh is built or file written.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import femgran  # noqa: F401  (imports dolfinx_solver, which must precede dolfinx)

# isort: split

import dolfinx.io
import pytest
from mpi4py import MPI

from femgran import scenes
from femgran.cli import main
from femgran.initial import percent_small
from femgran.scene import from_dict

ROOT = Path(__file__).resolve().parents[2]

BAD_SCENE = """\
name = "bad"
[[species]]
name = "g"
diameter = -0.003
[geometry]
slpoe = 10.0
[initial]
aspect_ratio = 2.0
"""
BAD_MESSAGES = [
    "species[0].diameter: must be > 0 and <= 0.1 m, got -0.003",
    "geometry.slpoe: unknown key, did you mean slope?",
]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_list_prints_every_packaged_name(capsys):
    code, out, err = run(capsys, "list")
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert [line.split()[0] for line in lines] == scenes.names()
    assert len(lines) == 30  # set1-6, A1.1-A2.7, B1.1-B2.4, sloped-set1, unstructured-set1
    for line, name in zip(lines, scenes.names()):
        assert line.endswith(scenes.get(name).description), name
    assert "(27 % small)" in next(line for line in lines if line.startswith("A1.4 "))


def test_show_prints_toml_that_reparses_into_the_same_scene(capsys):
    code, out, err = run(capsys, "show", "A1.4")
    assert code == 0 and err == ""
    scene = scenes.get("A1.4")
    # the derived quantities are TOML comments, so the whole output is the scene
    assert from_dict(tomllib.loads(out)) == scene
    header = [line for line in out.splitlines() if line.startswith("#")]
    assert header[0].startswith("# A1.4: ")
    assert "# column x0 = 0.1 m, h0 = 0.3 m, a = 3; channel 1.5 m x 0.6 m" in header
    assert "# simulated species: small-0.2mm, large-3mm" in header
    # the title quotes the thesis's 27 %; the derived line gives the layered column's own value
    # (28.6 %: the small grains' share of the solid volume of the Fedors–Landel optimum layer,
    # see tests/unit/test_initial.py)
    assert header[0].endswith("experiment 4 of table 3.3 (27 % small)")
    (line,) = [h for h in header if "initial % small" in h]
    assert line == "# initial % small (table 3.3 definition) = 28.6 %"
    assert float(re.search(r"= ([\d.]+) %", line).group(1)) == pytest.approx(
        percent_small(scene), abs=0.05
    )


def test_show_monodisperse_has_no_percent_small_and_applies_sets(capsys):
    code, out, _ = run(
        capsys, "show", "set1", "--set", "initial.aspect_ratio=2", "--set", "physics.fluid=none"
    )
    assert code == 0 and "% small" not in out
    s = from_dict(tomllib.loads(out))
    assert s == scenes.get("set1", ["initial.aspect_ratio=2", "physics.fluid=none"])
    # the thesis's rule: a = 2 keeps x0 = 0.1 m, h0 = a x0 and H = 2 h0
    assert (s.x0, s.h0, s.geometry.height) == (0.1, pytest.approx(0.2), pytest.approx(0.4))
    assert s.physics.fluid == "none" and not s.has_fluid
    assert "fluid model: none" in out


def test_validate_good_file_and_packaged_name(tmp_path, capsys):
    p = tmp_path / "good.toml"
    p.write_text(scenes.get("set4").to_toml())
    code, out, err = run(capsys, "validate", str(p))
    assert code == 0 and err == ""
    assert out == f"{p}: valid (set4, 1 species, fluid k-epsilon)\n"
    code, out, _ = run(capsys, "validate", "B2.3")
    assert code == 0 and out.startswith("B2.3: valid (B2.3, 2 species")


def test_validate_bad_file_exits_2_names_paths_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = tmp_path / "bad.toml"
    p.write_text(BAD_SCENE)
    code, out, err = run(capsys, "validate", str(p))
    assert code == 2 and out == ""
    assert err.splitlines()[0] == f"femgran: invalid scene {p}:"
    for message in BAD_MESSAGES:
        assert f"  {message}" in err.splitlines()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.parametrize(
    "override, message",
    [
        ("species[0].diameter=-1", "species[0].diameter: must be > 0 and <= 0.1 m, got -1"),
        ("geometry.slpoe=10", "geometry.slpoe: unknown key, did you mean slope?"),
        ("species[3].diameter=0.001", "species[3]: index out of range (the list has 1 items)"),
        ("initial.aspect_ratio", "--set initial.aspect_ratio: expected dotted.key=value"),
        ("physics.fluid=lava", "physics.fluid: must be one of"),
    ],
)
def test_bad_set_exits_2(capsys, override, message):
    code, out, err = run(capsys, "validate", "set1", "--set", override)
    assert code == 2 and out == ""
    assert err.startswith("femgran: invalid scene") and message in err


def test_good_set_is_applied(capsys):
    code, out, _ = run(capsys, "show", "set1", "--set", "species[0].diameter=0.0007")
    assert code == 0
    assert from_dict(tomllib.loads(out)).species[0].diameter == 0.0007


def test_unknown_scene_suggests_nearest(capsys):
    code, out, err = run(capsys, "show", "sett1")
    assert code == 2 and out == "" and "did you mean set1?" in err


def test_mesh_writes_msh_xdmf_and_report(tmp_path, capsys):
    out_dir = tmp_path / "mesh"
    code, out, err = run(
        capsys, "mesh", "set1", "--set", "numerics.fem.h=0.05", "--out", str(out_dir)
    )
    assert code == 0, err
    names = {p.name for p in out_dir.iterdir()}
    assert {"channel.msh", "channel.xdmf", "channel.h5", "mesh.json"} <= names
    # channel 1.5 m x 2 h0 = 0.6 m at h = 0.05 m: 30 x 12 structured quadrilaterals
    report = json.loads((out_dir / "mesh.json").read_text())
    assert report["cells"] == 30 * 12 == 360 and report["vertices"] == 31 * 13
    assert report["cell_type"] == "quadrilateral"
    assert report["area"] == pytest.approx(1.5 * 0.6, rel=1e-12)
    assert report["h_min"] == pytest.approx(0.05, rel=1e-9)
    assert report["h_max"] == pytest.approx(0.05, rel=1e-9)
    assert report["quality_min"] == pytest.approx(1.0, abs=1e-9)
    lines = out.splitlines()
    assert lines[0].startswith("360 quadrilateral cells, 403 vertices, edges 0.05-0.05 m")
    assert lines[1] == "quality (scaled Jacobian, 1 = ideal): min 1.000, mean 1.000"
    assert lines[2] == f"wrote {out_dir / 'channel.xdmf'} and {out_dir / 'channel.msh'}"
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, out_dir / "channel.xdmf", "r") as xdmf:
        mesh = xdmf.read_mesh(name="mesh")
        mesh.topology.create_connectivity(1, 2)
        tags = xdmf.read_meshtags(mesh, name="facet_tags")
    assert mesh.topology.index_map(2).size_global == 360
    # bottom 1, right 2, top 3, left 4: 30, 12, 30 and 12 edges
    assert sorted((int(v), int((tags.values == v).sum())) for v in set(tags.values)) == [
        (1, 30),
        (2, 12),
        (3, 30),
        (4, 12),
    ]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["set1", "--set", "numerics.fem.h=0.2"], "numerics.fem.h: must be <= half the column's"),
        (["set1", "--set", "geometry.mesh=hex"], "geometry.mesh: must be one of"),
        (["sett1"], "did you mean set1?"),
    ],
)
def test_bad_scene_in_mesh_writes_no_folder(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)  # the default --out is results/mesh-NAME under the cwd
    code, out, err = run(capsys, "mesh", *argv, "--out", str(tmp_path / "mesh"))
    assert code == 2 and out == "" and message in err
    code, _, _ = run(capsys, "mesh", *argv)
    assert code == 2
    assert list(tmp_path.iterdir()) == []


def test_missing_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2 and "usage: femgran" in capsys.readouterr().err


def test_console_entry_exit_status(tmp_path):
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
    }

    def femgran_cli(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "femgran.cli", *argv],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
            cwd=tmp_path,
        )

    done = femgran_cli("list")
    assert done.returncode == 0, done.stderr
    assert [line.split()[0] for line in done.stdout.splitlines()] == scenes.names()
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD_SCENE)
    done = femgran_cli("validate", str(bad))
    assert done.returncode == 2 and done.stdout == ""
    for message in BAD_MESSAGES:
        assert message in done.stderr
