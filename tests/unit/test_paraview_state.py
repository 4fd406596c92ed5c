"""The ParaView output of both backends (issue 4): ``fields.pvd`` and the state ``collapse.pvsm``.

Without ParaView: the state names the run's series, colours the cell array c over 0..c* and
draws arrows of u_solid, arrays the series holds; the FEM series on 2 ranks holds every cell
once with the serial values. With ParaView's pvpython (and xvfb-run, Debian's ParaView renders
through X only): the state loads, follows the series' times, and the picture at the last time
shows the packed column in the top colour of the map and the empty channel in the bottom one.
"""

import json
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from femgran import scenes
from femgran.io import COLLAPSE_STATE, write_collapse_state
from femgran.run import run

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fem"))
from _ranks import MPIEXEC, run_on_ranks  # noqa: E402

C_STAR = 0.6  # set1's glass beads
FV = ["numerics.fv.dx=0.04", "time.t_end=0.05", "output.png=false"]
FEM = ["numerics.fem.h=0.04", "numerics.fem.dt=0.005", "time.t_end=0.05", "output.png=false"]
DENSITY = 2500.0  # set1's glass, kg/m³


def proxies(state: Path, kind: str) -> list[ET.Element]:
    return [p for p in ET.parse(state).getroot().iter("Proxy") if p.get("type") == kind]


def values(proxy: ET.Element, name: str) -> list[str]:
    prop = next(p for p in proxy if p.tag == "Property" and p.get("name") == name)
    return [e.get("value") for e in prop if e.tag == "Element"]


def series_files(pvd: Path) -> list[tuple[float, Path]]:
    root = ET.parse(pvd).getroot()
    return [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in root.iter("DataSet")]


def check_state(out: Path) -> dict:
    """The state's references against the written series; returns its camera."""
    state = out / COLLAPSE_STATE
    (reader,) = proxies(state, "PVDReader")
    assert Path(values(reader, "FileName")[0]) == (out / "fields.pvd").resolve()
    files = series_files(out / "fields.pvd")
    assert len(files) >= 2 and all(f.is_file() for _, f in files)
    import pyvista

    arrays = set(pyvista.read(str(files[-1][1])).cell_data.keys())
    surface = [
        p
        for p in proxies(state, "GeometryRepresentation")
        if values(p, "ColorArrayName")[-1] == "c"
    ]
    assert len(surface) == 1 and values(surface[0], "ColorArrayName")[3] == "1"  # cell data
    assert "c" in arrays and "u_solid" in arrays
    (glyph,) = proxies(state, "Glyph")
    assert values(glyph, "OrientationArray")[-1] == values(glyph, "ScaleArray")[-1] == "u_solid"
    (lut,) = proxies(state, "PVLookupTable")
    x = [float(v) for v in values(lut, "RGBPoints")[::4]]
    assert x[0] == 0 and x[-1] == pytest.approx(C_STAR, rel=1e-12)
    assert values(lut, "AutomaticRescaleRangeMode") == ["-1"]  # "Never": fixed at 0..c*
    (view,) = proxies(state, "RenderView")
    assert values(view, "CameraParallelProjection") == ["1"]
    assert values(view, "InteractionMode") == ["1"]  # 2-D
    assert proxies(state, "TimeToTextConvertor")
    centre = [float(v) for v in values(view, "CameraFocalPoint")]
    return {
        "cx": centre[0],
        "cy": centre[1],
        "scale": float(values(view, "CameraParallelScale")[0]),
    }


def solid_volume(files: list[Path]) -> float:
    """∫ c dA over the cells of the pieces, each cell once (ghost cells left out)."""
    import pyvista

    total = 0.0
    for f in files:
        m = pyvista.read(str(f)).compute_cell_sizes(length=False, volume=False)
        own = np.ones(m.n_cells, bool)
        if "vtkGhostType" in m.cell_data:
            own = (m.cell_data["vtkGhostType"] & 1) == 0
        total += float(np.sum(m.cell_data["c"][own] * m.cell_data["Area"][own]))
    return total


def test_template_fills_in_c_star_and_the_channel(tmp_path):
    state = write_collapse_state(
        tmp_path / "s.pvsm", tmp_path / "fields.pvd", 0.55, (0.0, 2.0, -0.1, 0.5)
    )
    text = state.read_text()
    assert "${" not in text
    (lut,) = proxies(state, "PVLookupTable")
    assert [float(v) for v in values(lut, "RGBPoints")[::4]] == pytest.approx(
        [0, 0.1375, 0.275, 0.4125, 0.55]
    )
    (view,) = proxies(state, "RenderView")
    assert float(values(view, "CameraFocalPoint")[0]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="c_star"):
        write_collapse_state(tmp_path / "s.pvsm", tmp_path / "fields.pvd", 0.0, (0, 1, 0, 1))
    with pytest.raises(ValueError, match="bounds"):
        write_collapse_state(tmp_path / "s.pvsm", tmp_path / "fields.pvd", 0.6, (0, 0, 0, 1))


@pytest.mark.parametrize("backend, extra", [("fv", FV), ("fem", FEM)])
def test_every_run_writes_a_state_on_its_series(tmp_path, backend, extra):
    res = run(scenes.get("set1", extra), backend=backend, out=tmp_path)
    assert res.status == "completed"
    check_state(tmp_path)
    times, files = zip(*series_files(tmp_path / "fields.pvd"))
    assert times[0] == 0 and times[-1] == pytest.approx(0.05)
    pieces = files[-1]
    if pieces.suffix == ".pvtu":
        pieces = [pieces.parent / p.get("Source") for p in ET.parse(pieces).getroot().iter("Piece")]
    else:
        pieces = [pieces]
    # the series holds c itself: the solver's solid mass at the last time
    mass = res.summary["species"][0]["mass_kg_per_m"]
    assert solid_volume(pieces) * DENSITY == pytest.approx(mass, rel=1e-9)


MPI_SCRIPT = textwrap.dedent(
    """
    import json, sys
    from mpi4py import MPI
    from femgran import scenes
    from femgran.run import run

    res = run(scenes.get("set1", json.loads(sys.argv[1])), backend="fem", out=sys.argv[2])
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps({"status": res.status}))
    """
)


@pytest.mark.mpi
def test_fem_series_and_state_on_two_ranks(tmp_path):
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    out = tmp_path / "out"
    src = MPI_SCRIPT.replace("sys.argv[1]", repr(json.dumps(FEM))).replace(
        "sys.argv[2]", repr(str(out))
    )
    assert run_on_ranks(tmp_path, src, "fem_pv.py", 2)["status"] == "completed"
    check_state(out)
    last = series_files(out / "fields.pvd")[-1][1]
    pieces = [last.parent / p.get("Source") for p in ET.parse(last).getroot().iter("Piece")]
    assert len(pieces) == 2 and all(p.is_file() for p in pieces)
    mass = json.loads((out / "summary.json").read_text())["species"][0]["mass_kg_per_m"]
    assert solid_volume(pieces) * DENSITY == pytest.approx(mass, rel=1e-9)


RENDER = textwrap.dedent(
    """
    import json, sys
    from paraview.simple import (GetActiveView, GetAnimationScene, GetTimeKeeper, LoadState,
                                 SaveScreenshot)

    state, png = sys.argv[1], sys.argv[2]
    LoadState(state, **({"data_directory": sys.argv[3]} if len(sys.argv) > 3 else {}))
    scene = GetAnimationScene()
    times = list(GetTimeKeeper().TimestepValues)
    info = {"end": scene.EndTime, "times": times}
    scene.AnimationTime = times[-1]
    view = GetActiveView()
    view.StillRender()  # not simple.Render: its first call resets the camera
    SaveScreenshot(png, view, ImageResolution=[1600, 700])
    print("JSON" + json.dumps(info))
    """
)


def pvpython() -> list[str]:
    if shutil.which("pvpython") is None:
        pytest.skip(
            "ParaView's pvpython is not installed (apt-get install paraview); it is a"
            " diagnostic tool, not a dependency of femgran"
        )
    if shutil.which("xvfb-run") is None:
        pytest.skip(
            "xvfb-run is not installed (apt-get install xvfb): Debian's pvpython renders"
            " through X only"
        )
    return ["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", "pvpython"]


def render(tmp_path: Path, state: Path, png: Path, *data_directory: Path) -> dict:
    script = tmp_path / "render.py"
    script.write_text(RENDER)
    for _ in range(3):
        done = subprocess.run(
            pvpython() + [str(script), str(state), str(png), *map(str, data_directory)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        # a virtual X server that did not come up (seen 1 in 10 runs on this machine, while
        # other jobs start theirs) is no fault of the state: try again
        if "vtkXOpenGLRenderWindow::CreateAWindow" not in done.stderr:
            break
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("JSON")]
    assert done.returncode == 0 and line, done.stdout[-2000:] + done.stderr[-2000:]
    return json.loads(line[-1][4:])


def colour_at(png: Path, camera: dict, x: float, y: float) -> np.ndarray:
    """Median RGB (0..255) of a 9 × 9 pixel patch at the point (x, y) of the channel."""
    import matplotlib.image

    img = matplotlib.image.imread(str(png))[..., :3] * 255
    height, width = img.shape[:2]
    px_per_m = height / 2 / camera["scale"]
    i = int(round(height / 2 - (y - camera["cy"]) * px_per_m))
    j = int(round(width / 2 + (x - camera["cx"]) * px_per_m))
    return np.median(img[i - 4 : i + 5, j - 4 : j + 5].reshape(-1, 3), axis=0)


@pytest.mark.parametrize("backend, extra", [("fv", FV), ("fem", FEM)])
def test_paraview_loads_the_state_and_shows_c(tmp_path, backend, extra):
    pv = pvpython()  # skip before the run
    assert pv
    out = tmp_path / "run"
    run(scenes.get("set1", extra), backend=backend, out=out)
    camera = check_state(out)
    import pyvista

    last = pyvista.read(str(series_files(out / "fields.pvd")[-1][1]))
    packed, empty = (0.02, 0.06), (1.2, 0.4)
    c = [last.cell_data["c"][last.find_containing_cell([*p, 0.0])] for p in (packed, empty)]
    assert c[0] > 0.99 * C_STAR and c[1] == 0
    info = render(tmp_path, out / COLLAPSE_STATE, tmp_path / "collapse.png")
    times = [t for t, _ in series_files(out / "fields.pvd")]
    assert info["times"] == pytest.approx(times)
    assert info["end"] == pytest.approx(times[-1])  # the state follows the series' times
    top = colour_at(tmp_path / "collapse.png", camera, *packed)
    bottom = colour_at(tmp_path / "collapse.png", camera, *empty)
    # viridis: yellow (253, 231, 37) at c*, dark violet (68, 1, 84) at 0
    assert top[0] > 200 and top[1] > 190 and top[2] < 90, top
    assert bottom[0] < 100 and bottom[1] < 40 and bottom[2] > 60, bottom
    # the folder moved: found again through LoadState's data_directory
    moved = tmp_path / "moved"
    out.rename(moved)
    again = render(tmp_path, moved / COLLAPSE_STATE, tmp_path / "moved.png", moved)
    assert again["times"] == pytest.approx(times)
    assert np.allclose(colour_at(tmp_path / "moved.png", camera, *packed), top, atol=3)
