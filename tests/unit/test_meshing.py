"""Channel meshes: geometry, tags, structure, quality report, files, and the .geo twin."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import femgran  # noqa: F401  (imports dolfinx_solver, which must precede dolfinx)

# isort: split

import dolfinx
import dolfinx.io
import gmsh
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from femgran import meshing
from femgran.meshing import TAGS, ChannelSpec

GEO = Path(__file__).resolve().parents[2] / "meshes" / "channel.geo"
L, H, DX = 0.3, 0.1, 0.01  # m: a small channel, so every mesh here builds in milliseconds

FLAT = {kind: ChannelSpec(L, H, DX, kind) for kind in ("quad", "tri")}
FLAT["unstructured"] = ChannelSpec(
    L, H, DX, "unstructured", refine=2.0, column_x0=0.1, column_h0=0.05
)
SLOPED = {
    (kind, slope): ChannelSpec(
        L,
        H,
        DX,
        kind,
        slope=slope,
        slope_length=0.1,
        refine=2.0 if kind == "unstructured" else 1.0,
        column_x0=0.05,
        column_h0=0.05,
    )
    for kind in meshing.KINDS
    for slope in (10.0, 30.0)
}
ALL = {**{(k, 0.0): s for k, s in FLAT.items()}, **SLOPED}
IDS = [f"{kind}-{slope:g}deg" for kind, slope in ALL]
# unstructured meshes that follow a column's outline (meshing._conforming_column): a layer
# wall to wall, and a block in the middle of a 20° reach
CONFORMING = {
    "layer": ChannelSpec(L, H, DX, "unstructured", column_x0=L, column_h0=0.04),
    "block-20deg": ChannelSpec(L, H, DX, "unstructured", slope=20.0, slope_length=0.2,
                               refine=2.0, column_start=0.05, column_x0=0.15, column_h0=0.03),
}

_cache: dict[ChannelSpec, dolfinx.io.gmsh.MeshData] = {}


def mesh_of(spec: ChannelSpec) -> dolfinx.io.gmsh.MeshData:
    if spec not in _cache:
        _cache[spec] = meshing.create_mesh(spec, MPI.COMM_SELF)
    return _cache[spec]


def integral(meshdata, tag: int | None = None) -> float:
    """Area of the cells (tag None) or length of the facets tagged ``tag``, by assembly."""
    mesh = meshdata.mesh
    one = fem.Constant(mesh, dolfinx.default_scalar_type(1.0))
    if tag is None:
        measure = ufl.Measure("dx", domain=mesh, subdomain_data=meshdata.cell_tags)(
            meshing.CELL_TAG
        )
    else:
        measure = ufl.Measure("ds", domain=mesh, subdomain_data=meshdata.facet_tags)(tag)
    local = fem.assemble_scalar(fem.form(one * measure))
    return mesh.comm.allreduce(local, op=MPI.SUM)


def facet_endpoints(meshdata, tag: int) -> np.ndarray:
    """Coordinates (facets, 2 ends, 2) of the facets tagged ``tag`` (m)."""
    mesh = meshdata.mesh
    facets = meshdata.facet_tags.find(tag)
    dofs = dolfinx.mesh.entities_to_geometry(mesh, 1, facets)
    return mesh.geometry.x[dofs][:, :, :2]


@pytest.mark.parametrize("spec", ALL.values(), ids=IDS)
def test_cell_area_is_the_channel_area(spec):
    meshdata = mesh_of(spec)
    area = meshing.channel_area(spec)
    assert integral(meshdata) == pytest.approx(area, rel=1e-10, abs=0)
    # Every cell is in the "channel" group.
    assert meshdata.cell_tags.values.size == meshdata.mesh.topology.index_map(2).size_local
    assert set(meshdata.cell_tags.values) == {meshing.CELL_TAG}


def test_channel_area_formula():
    spec = SLOPED[("quad", 30.0)]
    rise = 0.1 * math.tan(math.radians(30.0))
    # Trapezoid over the reach plus the rectangle over the run-out.
    expected = 0.1 * (H + rise + H) / 2 + (L - 0.1) * (H + rise)
    assert meshing.channel_area(spec) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("spec", ALL.values(), ids=IDS)
def test_tagged_wall_lengths(spec):
    meshdata = mesh_of(spec)
    expected = meshing.facet_lengths(spec)
    for name, tag in TAGS.items():
        assert integral(meshdata, tag) == pytest.approx(
            expected.get(name, 0.0), rel=1e-10, abs=1e-14
        ), name
    if spec.sloped:
        assert expected["slope_bed"] == pytest.approx(0.1 / math.cos(math.radians(spec.slope)))
        assert expected["bottom"] == pytest.approx(L - 0.1)
    # Only exterior facets are tagged, and all of them are.
    mesh = meshdata.mesh
    mesh.topology.create_connectivity(1, 2)
    exterior = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    assert np.array_equal(np.sort(meshdata.facet_tags.indices), np.sort(exterior))


@pytest.mark.parametrize("spec", ALL.values(), ids=IDS)
def test_tagged_facets_lie_on_their_walls(spec):
    meshdata = mesh_of(spec)
    walls = {
        "bottom": lambda x: np.abs(x[..., 1]),
        "top": lambda x: np.abs(x[..., 1] - spec.top),
        "left": lambda x: np.abs(x[..., 0]),
        "right": lambda x: np.abs(x[..., 0] - L),
        # Distance to the line through (0, rise) and (slope_length, 0).
        "slope_bed": lambda x: np.abs(x[..., 1] - spec.rise * (1 - x[..., 0] / 0.1)),
    }
    for name, distance in walls.items():
        ends = facet_endpoints(meshdata, TAGS[name])
        if name == "slope_bed" and not spec.sloped:
            assert ends.size == 0
            continue
        assert ends.size > 0, name
        assert distance(ends).max() < 1e-12, name
        if name == "bottom" and spec.sloped:
            assert ends[..., 0].min() == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize("kind", meshing.KINDS)
@pytest.mark.parametrize("slope", [10.0, 30.0])
def test_sloped_bed_has_the_requested_angle(kind, slope):
    spec = SLOPED[(kind, slope)]
    meshdata = mesh_of(spec)
    ends = facet_endpoints(meshdata, TAGS["slope_bed"])
    d = ends[:, 1] - ends[:, 0]
    d *= np.sign(d[:, :1])  # every facet pointing downstream
    angles = np.arctan2(-d[:, 1], d[:, 0])
    assert np.abs(angles - math.radians(slope)).max() < 1e-8
    # The outward normal integrated over the bed points down the reach's normal.
    mesh = meshdata.mesh
    n = ufl.FacetNormal(mesh)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=meshdata.facet_tags)(TAGS["slope_bed"])
    nx = fem.assemble_scalar(fem.form(n[0] * ds))
    ny = fem.assemble_scalar(fem.form(n[1] * ds))
    assert math.atan2(-nx, -ny) == pytest.approx(math.radians(slope), abs=1e-8)


def test_structured_quad_mesh_is_the_finite_volume_grid():
    spec = FLAT["quad"]
    mesh = mesh_of(spec).mesh
    nx, ny = round(L / DX), round(H / DX)
    assert meshing.structured_counts(spec) == {"nx": nx, "ny": ny}
    assert mesh.topology.cell_type == dolfinx.mesh.CellType.quadrilateral
    assert mesh.topology.index_map(2).size_global == nx * ny == 300
    x = mesh.geometry.x
    assert np.allclose(np.unique(x[:, 0].round(12)), np.linspace(0, L, nx + 1), atol=1e-12)
    assert np.allclose(np.unique(x[:, 1].round(12)), np.linspace(0, H, ny + 1), atol=1e-12)


def test_structured_counts_round_to_nearest():
    spec = ChannelSpec(0.3, 0.1, 0.007)  # 42.86 and 14.29 cells
    assert meshing.structured_counts(spec) == {"nx": 43, "ny": 14}
    assert mesh_of(spec).mesh.topology.index_map(2).size_global == 43 * 14
    assert meshing.structured_counts(ChannelSpec(0.3, 0.1, 0.3 / 20.55))["nx"] == 21
    assert meshing.structured_counts(ChannelSpec(0.3, 0.1, 0.3 / 20.45))["nx"] == 20


def test_structured_tri_mesh_splits_each_quad():
    spec = FLAT["tri"]
    mesh = mesh_of(spec).mesh
    assert mesh.topology.cell_type == dolfinx.mesh.CellType.triangle
    assert mesh.topology.index_map(2).size_global == 2 * 30 * 10
    assert mesh.topology.index_map(0).size_global == 31 * 11


@pytest.mark.parametrize("kind", ["quad", "tri"])
def test_sloped_structured_mesh_is_two_patches(kind):
    spec = SLOPED[(kind, 10.0)]
    counts = meshing.structured_counts(spec)
    rise = 0.1 * math.tan(math.radians(10.0))
    assert counts == {"nx": 30, "ny": round((H + rise) / DX), "nx_slope": 10, "nx_runout": 20}
    cells = counts["nx"] * counts["ny"] * (1 if kind == "quad" else 2)
    mesh = mesh_of(spec).mesh
    assert mesh.topology.index_map(2).size_global == cells
    # The patches share the column of vertices at x = slope_length.
    on_divide = np.isclose(mesh.geometry.x[:, 0], 0.1, atol=1e-12)
    assert on_divide.sum() == counts["ny"] + 1


def test_unstructured_mesh_is_refined_near_bed_and_column():
    coarse = meshing.mesh_report(mesh_of(ChannelSpec(L, H, DX, "unstructured")).mesh)
    fine = meshing.mesh_report(mesh_of(FLAT["unstructured"]).mesh)
    assert coarse["h_min"] > 0.6 * DX
    assert fine["h_min"] < 0.6 * DX  # h / refine = 5 mm near the bed
    assert fine["cells"] > 1.5 * coarse["cells"]
    # Cells within h of the bed are small, away from bed and column they are not.
    mesh = mesh_of(FLAT["unstructured"]).mesh
    cells = np.arange(mesh.topology.index_map(2).size_local, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(mesh, 2, cells)
    size = mesh.h(2, cells)
    near_bed = mid[:, 1] < 0.5 * DX
    in_column = (mid[:, 0] < 0.1) & (mid[:, 1] > 0.02) & (mid[:, 1] < 0.05)
    far = (mid[:, 1] > 0.07) & (mid[:, 0] > 0.2)
    assert size[near_bed].mean() < 0.75 * DX
    assert size[in_column].mean() < 0.75 * DX
    assert size[far].mean() > 0.85 * DX


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"length": 0.0}, "length"),
        ({"height": -0.1}, "height"),
        ({"h": 0.0}, "h"),
        ({"h": 0.2}, "h"),
        ({"h": float("nan")}, "h"),
        ({"h": "0.01"}, "h"),
        ({"kind": "hex"}, "kind"),
        ({"slope": -5.0}, "slope"),
        ({"slope": 75.0}, "slope"),
        ({"slope": 10.0, "slope_length": 0.0}, "slope_length"),
        ({"slope": 10.0, "slope_length": L}, "slope_length"),
        ({"slope_length": -0.1}, "slope_length"),
        ({"refine": 0.5}, "refine"),
        ({"column_x0": -0.1}, "column_x0"),
        ({"column_h0": 2 * H}, "column_h0"),
    ],
)
def test_invalid_spec_names_the_field(changes, field):
    spec = ChannelSpec(**{"length": L, "height": H, "h": DX, **changes})
    with pytest.raises(ValueError, match=rf"^geometry\.{field}: must .*, got "):
        spec.validate()
    # Rejected before gmsh starts, and gmsh is not left running.
    with pytest.raises(ValueError, match=rf"^geometry\.{field}:"):
        meshing.create_mesh(spec, MPI.COMM_SELF)
    assert not gmsh.isInitialized()


def test_valid_specs_pass_validation():
    for spec in ALL.values():
        spec.validate()
    ChannelSpec(L, H, DX, slope=0.0, slope_length=0.1).validate()  # ignored when flat


def test_gmsh_is_finalized_when_building_fails(monkeypatch):
    def broken(spec, name="channel"):
        gmsh.model.add(name)
        raise RuntimeError("boom")

    monkeypatch.setattr(meshing, "build_gmsh_model", broken)
    with pytest.raises(RuntimeError, match="boom"):
        meshing.create_mesh(FLAT["quad"], MPI.COMM_SELF)
    assert not gmsh.isInitialized()


def test_gmsh_is_silent(capfd):
    meshing.create_mesh(ChannelSpec(L, H, 0.02, "unstructured", refine=2.0), MPI.COMM_SELF)
    out, _ = capfd.readouterr()
    assert out == ""
    assert not gmsh.isInitialized()


def test_callers_gmsh_session_is_left_running():
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("mine")
        models = gmsh.model.list()
        meshdata = meshing.create_mesh(FLAT["quad"], MPI.COMM_SELF)
        assert meshdata.mesh.topology.index_map(2).size_global == 300
        assert gmsh.isInitialized()
        assert gmsh.model.list() == models
        assert gmsh.model.getCurrent() == "mine"
        assert gmsh.option.getNumber("General.Terminal") == 0
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("spec", ALL.values(), ids=IDS)
def test_mesh_report_is_plausible(spec):
    mesh = mesh_of(spec).mesh
    report = meshing.mesh_report(mesh)
    assert report["cells"] == mesh.topology.index_map(2).size_global
    assert report["vertices"] == mesh.topology.index_map(0).size_global
    assert report["area"] == pytest.approx(meshing.channel_area(spec), rel=1e-12)
    assert 0 < report["h_min"] <= report["h_max"] <= report["diameter_max"]
    assert report["diameter_min"] <= report["diameter_max"]
    assert 0 < report["quality_min"] <= report["quality_mean"] <= 1 + 1e-12
    if spec.kind == "quad":
        assert report["cell_type"] == "quadrilateral"
        # Columns are h wide, so the edges along the reach are h / cos(slope) long.
        assert report["h_max"] == pytest.approx(DX / math.cos(math.radians(spec.slope)), rel=0.1)
        assert report["quality_min"] > 0.8
    elif spec.kind == "tri":
        assert report["h_max"] == pytest.approx(DX * math.sqrt(2), rel=0.35)
    else:
        assert report["h_max"] < 1.4 * DX  # frontal-Delaunay edges scatter around h
        assert report["quality_min"] > 0.5
        assert report["quality_mean"] > 0.9


def test_quality_measures_on_known_cells():
    quad = meshing.mesh_report(mesh_of(FLAT["quad"]).mesh)
    assert quad["quality_min"] == pytest.approx(1.0, abs=1e-12)
    assert quad["h_min"] == pytest.approx(DX, rel=1e-9)
    assert quad["h_max"] == pytest.approx(DX, rel=1e-9)
    assert quad["diameter_max"] == pytest.approx(DX * math.sqrt(2), rel=1e-9)
    # Right isosceles triangles: 2 r / R = 2 (sqrt 2 - 1).
    tri = meshing.mesh_report(mesh_of(FLAT["tri"]).mesh)
    assert tri["quality_min"] == pytest.approx(2 * (math.sqrt(2) - 1), rel=1e-9)
    assert tri["quality_mean"] == pytest.approx(2 * (math.sqrt(2) - 1), rel=1e-9)
    # Sheared quadrilaterals over the reach: the scaled Jacobian drops below 1.
    sloped = meshing.mesh_report(mesh_of(SLOPED[("quad", 30.0)]).mesh)
    assert 0.5 < sloped["quality_min"] < 0.99


def _single_cell_mesh(cell: str, x: list[list[float]]) -> dolfinx.mesh.Mesh:
    import basix.ufl

    domain = ufl.Mesh(basix.ufl.element("Lagrange", cell, 1, shape=(2,)))
    cells = np.arange(len(x), dtype=np.int64)[None, :]
    return dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, domain, np.array(x))


def test_quality_of_an_equilateral_triangle_and_a_rhombus():
    s = math.sqrt(3) / 2
    tri = _single_cell_mesh("triangle", [[0, 0], [1, 0], [0.5, s]])
    assert meshing.cell_quality(tri) == pytest.approx([1.0], rel=1e-12)
    # Rhombus with 60 degree corners; DOLFINx numbers quadrilaterals as a tensor product.
    quad = _single_cell_mesh("quadrilateral", [[0, 0], [1, 0], [0.5, s], [1.5, s]])
    assert meshing.cell_quality(quad) == pytest.approx([s], rel=1e-12)
    # Right trapezoid: corners of 90, 135, 45 and 90 degrees; the worst corner counts.
    quad = _single_cell_mesh("quadrilateral", [[0, 0], [1, 0], [0, 1], [2, 1]])
    assert meshing.cell_quality(quad) == pytest.approx([math.sqrt(0.5)], rel=1e-12)
    # Non-convex (a dart): a reflex corner gives a negative quality.
    quad = _single_cell_mesh("quadrilateral", [[0, 0], [1, 0], [0, 1], [0.3, 0.3]])
    assert meshing.cell_quality(quad)[0] < 0
    # A scaled, translated copy has the same quality.
    quad = _single_cell_mesh("quadrilateral", [[3, 1], [5, 1], [4, 1 + 2 * s], [6, 1 + 2 * s]])
    assert meshing.cell_quality(quad) == pytest.approx([s], rel=1e-12)


def test_describe_is_short_and_complete():
    text = meshing.describe(meshing.mesh_report(mesh_of(FLAT["quad"]).mesh))
    assert "300 quadrilateral cells" in text
    assert "341 vertices" in text
    assert "0.01" in text and "min 1.000" in text
    assert len(text.splitlines()) == 2


@pytest.mark.parametrize(
    "key", [("quad", 0.0), ("unstructured", 30.0)], ids=["quad-flat", "unstructured-30deg"]
)
def test_write_mesh_gives_readable_xdmf(tmp_path, key):
    spec = ALL[key]
    meshdata = mesh_of(spec)
    path = meshing.write_mesh(meshdata, tmp_path / "out" / "channel.anything")
    assert path == tmp_path / "out" / "channel.xdmf"
    assert path.exists() and path.with_suffix(".h5").exists()
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, path, "r") as xdmf:
        mesh = xdmf.read_mesh(name="mesh")
        mesh.topology.create_connectivity(1, 2)
        facet_tags = xdmf.read_meshtags(mesh, name="facet_tags")
        mesh.topology.create_connectivity(2, 2)
        cell_tags = xdmf.read_meshtags(mesh, name="cell_tags")
    assert mesh.topology.index_map(2).size_global == meshdata.mesh.topology.index_map(2).size_global
    back = type("Back", (), {"mesh": mesh, "facet_tags": facet_tags, "cell_tags": cell_tags})
    for name, length in meshing.facet_lengths(spec).items():
        assert integral(back, TAGS[name]) == pytest.approx(length, rel=1e-10), name
    assert integral(back) == pytest.approx(meshing.channel_area(spec), rel=1e-10)


VTK_READ = """
import json, sys
import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet
from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

reader = vtkXdmfReader()
reader.SetFileName(sys.argv[1])
reader.Update()
blocks = reader.GetOutputDataObject(0)
out = {}
for i in range(blocks.GetNumberOfBlocks()):
    block = blocks.GetBlock(i)
    name = blocks.GetMetaData(i).Get(vtkCompositeDataSet.NAME())
    data = block.GetCellData().GetArray(name)
    values = [] if data is None else vtk_to_numpy(data).astype(int).tolist()
    out[name] = {"cells": block.GetNumberOfCells(), "values": values}
print(json.dumps(out))
"""


def test_written_xdmf_opens_in_vtk_xdmf_reader(tmp_path):
    """ParaView's "XDMF Reader" is VTK's vtkXdmfReader; it crashed on DOLFINx's xi:include."""
    pytest.importorskip("vtkmodules.vtkIOXdmf2")
    spec = ALL[("tri", 30.0)]
    meshdata = mesh_of(spec)
    path = meshing.write_mesh(meshdata, tmp_path / "channel")
    assert "xi:include" not in path.read_text()
    # In a child process: a reader crash must fail this test, not kill the test run.
    done = subprocess.run(
        [sys.executable, "-c", VTK_READ, str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr[-2000:]
    blocks = json.loads(done.stdout)
    assert set(blocks) == {"mesh", "cell_tags", "facet_tags"}
    cells = meshdata.mesh.topology.index_map(2).size_global
    assert blocks["mesh"]["cells"] == blocks["cell_tags"]["cells"] == cells
    assert set(blocks["cell_tags"]["values"]) == {meshing.CELL_TAG}
    counts = np.bincount(blocks["facet_tags"]["values"], minlength=6)
    expected = np.bincount(meshdata.facet_tags.values, minlength=6)
    assert np.array_equal(counts, expected) and counts[TAGS["slope_bed"]] == 10


def test_msh_file_is_written_and_reads_back(tmp_path):
    path = tmp_path / "channel.msh"
    meshdata = meshing.create_mesh(SLOPED[("tri", 10.0)], MPI.COMM_SELF, msh_path=path)
    assert path.exists()
    again = dolfinx.io.gmsh.read_from_msh(path, MPI.COMM_SELF, gdim=2)
    assert (
        again.mesh.topology.index_map(2).size_global
        == meshdata.mesh.topology.index_map(2).size_global
    )
    assert set(again.physical_groups) == {"bottom", "right", "top", "left", "slope_bed", "channel"}


# --- meshes/channel.geo must give the same mesh as build_gmsh_model -------------------------

_GEO_KIND = {"quad": 0, "tri": 1, "unstructured": 2}


def _fingerprint() -> tuple[np.ndarray, dict]:
    _, x, _ = gmsh.model.mesh.getNodes()
    groups = {}
    for dim in (1, 2):
        for d, tag in gmsh.model.getPhysicalGroups(dim):
            count = 0
            for entity in gmsh.model.getEntitiesForPhysicalGroup(d, tag):
                _, element_tags, _ = gmsh.model.mesh.getElements(d, entity)
                count += sum(len(t) for t in element_tags)
            groups[(d, tag, gmsh.model.getPhysicalName(d, tag))] = count
    nodes = x.reshape(-1, 3)
    return nodes[np.lexsort((nodes[:, 1], nodes[:, 0]))], groups


@pytest.mark.parametrize("spec", list(ALL.values()) + list(CONFORMING.values()),
                         ids=IDS + list(CONFORMING))
def test_geo_file_matches_the_python_builder(spec):
    with meshing.gmsh_session():
        meshing.build_gmsh_model(spec)
        nodes_py, groups_py = _fingerprint()
    with meshing.gmsh_session():
        for name, value in {
            "L": spec.length,
            "H": spec.height,
            "h": spec.h,
            "kind": _GEO_KIND[spec.kind],
            "slope": spec.slope,
            "slope_length": spec.slope_length,
            "refine": spec.refine,
            "column_x0": spec.column_x0,
            "column_h0": spec.column_h0,
            "column_start": spec.column_start,
        }.items():
            gmsh.parser.setNumber(name, [float(value)])
        gmsh.merge(str(GEO))  # merge, not open: open would clear the parser's numbers
        gmsh.model.mesh.generate(2)
        nodes_geo, groups_geo = _fingerprint()
    assert groups_geo == groups_py
    assert nodes_geo.shape == nodes_py.shape
    assert np.abs(nodes_geo - nodes_py).max() < 1e-12


@pytest.mark.parametrize("spec", CONFORMING.values(), ids=list(CONFORMING))
def test_unstructured_mesh_follows_the_column_outline(spec):
    """Every cell is inside the column or outside it: none is cut by its outline."""
    mesh = meshing.create_mesh(spec, MPI.COMM_SELF).mesh
    x = mesh.geometry.x[mesh.geometry.dofmaps[0]][:, :, :2]  # (cells, 3, 2)

    def depth_inside(p):  # > 0 strictly inside the column, < 0 outside (m)
        px, py = p[..., 0], p[..., 1]
        bed = (np.where(px < spec.slope_length, spec.rise * (1 - px / spec.slope_length), 0.0)
               if spec.sloped else 0.0)
        return np.minimum.reduce([px - spec.column_start, spec.column_x0 - px,
                                  spec.column_h0 - (py - bed)])

    inside = depth_inside(x.mean(axis=1)) > 0
    assert np.all(depth_inside(x[inside]) > -1e-12)  # whole cells in the column ...
    assert np.all(depth_inside(x[~inside]) < 1e-12)  # ... and out of it
    e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    expected = (spec.column_x0 - spec.column_start) * spec.column_h0
    assert area[inside].sum() == pytest.approx(expected, rel=1e-9)
