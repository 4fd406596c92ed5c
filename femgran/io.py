"""Output files: ParaView time series (VTX/ADIOS2, XDMF/HDF5), the ParaView state, PNG pictures.

Solvers never open files; these writers are called by the run loop's subscribers and by the
command line. Everything here is MPI-collective unless it says rank 0.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["write_fields_xdmf", "write_fields_vtx", "write_pvd", "write_collapse_state",
           "cell_field_png"]

_LINEAR_VTK = {69: 5, 70: 9}  # VTK_LAGRANGE_TRIANGLE -> VTK_TRIANGLE, _QUADRILATERAL -> VTK_QUAD


def write_fields_xdmf(path: Path, mesh, functions: Sequence, t: float = 0.0, facet_tags=None):
    """Write the mesh, its facet tags and cell/nodal fields to one XDMF file (ParaView)."""
    from dolfinx.io import XDMFFile

    path = Path(path)
    with XDMFFile(mesh.comm, str(path), "w") as xdmf:
        xdmf.write_mesh(mesh)
        if facet_tags is not None:
            mesh.topology.create_connectivity(mesh.topology.dim - 1, mesh.topology.dim)
            xdmf.write_meshtags(facet_tags, mesh.geometry)
        for f in functions:
            xdmf.write_function(f, t)
    if mesh.comm.rank == 0:
        _inline_includes(path)
    mesh.comm.barrier()
    return path


_INCLUDE = re.compile(r'<xi:include\s+xpointer="xpointer\((?P<target>[^"]*)\)"\s*/>')
_MESH_PARTS = {
    "/Xdmf/Domain/Grid/Geometry": ("Geometry",),
    "/Xdmf/Domain/Grid[@GridType='Uniform'][1]/*[self::Topology or self::Geometry]": (
        "Topology",
        "Geometry",
    ),
}


def _inline_includes(path: Path) -> None:
    """Replace DOLFINx's XIncludes of the mesh's topology and geometry by copies of them.

    VTK's vtkXdmfReader (ParaView's "XDMF Reader") crashes on the XPath ``xi:include`` that
    DOLFINx writes into every tag and function grid (see also ``meshing._inline_geometry``).
    The copies refer to the same HDF5 datasets, so nothing is duplicated on disk and DOLFINx
    reads the file as before. The first grid is the mesh (``write_mesh`` comes first).
    """
    text = path.read_text()
    parts = {
        tag: m.group(0)
        for tag in ("Topology", "Geometry")
        if (m := re.search(rf"<{tag}\b.*?</{tag}>", text, re.DOTALL)) is not None
    }

    def copy(match: re.Match) -> str:
        tags = _MESH_PARTS.get(match.group("target"))
        if tags is None or any(tag not in parts for tag in tags):
            return match.group(0)
        return "".join(parts[tag] for tag in tags)

    path.write_text(_INCLUDE.sub(copy, text))


def write_fields_vtx(path: Path, mesh, functions: Sequence, t: float = 0.0) -> Path:
    """Write functions of one space to a VTX (ADIOS2 ``.bp``) folder ParaView opens directly."""
    from dolfinx.io import VTXWriter

    path = Path(path)
    with VTXWriter(mesh.comm, str(path), list(functions), engine="BP4") as vtx:
        vtx.write(t)
    return path


def write_pvd(path: Path, entries: Sequence[tuple[float, str]]) -> Path:
    """Write a ParaView ``.pvd`` collection of ``(time, file relative to it)`` (serial)."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.12g}" part="0" file="{f}"/>' for t, f in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path


#: the ParaView state every run writes beside its ``fields.pvd`` (rank 0)
COLLAPSE_STATE = "collapse.pvsm"


def write_collapse_state(
    path: Path, series: Path, c_star: float, bounds: tuple[float, float, float, float]
) -> Path:
    """Write the ParaView state of the column collapse for the time series ``series``.

    The state (``femgran/templates/collapse.pvsm.template``, built once with pvpython by
    ``build_collapse_pvsm.py`` beside it) shows c of the cells over the fixed range 0..c*,
    arrows of u_solid (length |u| × H/20 s, H the channel's height), the time, and the channel
    ``bounds`` = (x_min, x_max, y_min, y_max) in a 2-D parallel projection. The series is
    named by its absolute path; for a moved folder load the state with ParaView's "Search
    files under specified directory" (pvpython: ``LoadState(path, data_directory=folder)``).
    Serial: the caller writes it on one rank.
    """
    from importlib.resources import files
    from string import Template

    if not 0 < c_star <= 1:
        raise ValueError(f"c_star: the packing fraction must be in (0, 1], got {c_star!r}")
    x0, x1, y0, y1 = bounds
    width, height = x1 - x0, y1 - y0
    if not (width > 0 and height > 0):
        raise ValueError(f"bounds: need x_min < x_max and y_min < y_max, got {bounds!r}")
    text = files("femgran.templates").joinpath("collapse.pvsm.template").read_text()
    # view 1600 × 700 px: half its height is the parallel scale; margins for the colour bar
    # below the channel and the time above it
    scale = max(0.72 * height, 0.55 * width * 700 / 1600)
    values = {f"c{i}": f"{c_star * i / 4:.12g}" for i in range(4)}
    values.update(
        c_star=f"{c_star:.12g}",
        series=str(Path(series).resolve()),
        cx=f"{x0 + width / 2:.12g}",
        cy=f"{y0 + height / 2 - 0.12 * height:.12g}",
        scale=f"{scale:.12g}",
        arrow_scale=f"{height / 20:.12g}",
    )
    path = Path(path)
    path.write_text(Template(text).substitute(values))
    return path


def cell_field_png(
    path: Path,
    mesh,
    values: np.ndarray,
    name: str,
    title: str = "",
    clim: tuple[float, float] | None = None,
) -> Path | None:
    """A PNG picture of a cell-wise field, rendered off-screen with pyvista (rank 0 writes).

    Args:
        path: the PNG file.
        mesh: a DOLFINx mesh.
        values: one value per local owned cell.
        name: the field's label in the colour bar.
        title: text drawn above the picture.
        clim: colour range; default the data range.

    Returns:
        The path on rank 0, None on other ranks.
    """
    import dolfinx.plot

    comm = mesh.comm
    tdim = mesh.topology.dim
    n_local = mesh.topology.index_map(tdim).size_local
    cells = np.arange(n_local, dtype=np.int32)
    topology, cell_types, x = dolfinx.plot.vtk_mesh(mesh, tdim, cells)
    if mesh.geometry.cmaps[0].degree == 1:
        # DOLFINx labels its cells as VTK Lagrange cells, which VTK tessellates into triangles
        # whose diagonals the picture then draws as mesh edges; degree-1 Lagrange cells are the
        # linear VTK cells with the same vertex order.
        for lagrange, linear in _LINEAR_VTK.items():
            cell_types = np.where(cell_types == lagrange, linear, cell_types).astype(
                cell_types.dtype
            )
    parts = comm.gather((topology, cell_types, x, np.asarray(values[:n_local])), root=0)
    if comm.rank != 0:
        return None
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    # no X server here: render through EGL (Mesa) instead of trying GLX first
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    pyvista.OFF_SCREEN = True
    grids = []
    for topo, ctypes, xx, vals in parts:
        if len(ctypes) == 0:
            continue
        g = pyvista.UnstructuredGrid(topo, ctypes, xx)
        g.cell_data[name] = vals
        grids.append(g)
    grid = grids[0] if len(grids) == 1 else pyvista.merge(grids)
    plotter = pyvista.Plotter(off_screen=True, window_size=(1600, 700))
    plotter.add_mesh(
        grid,
        scalars=name,
        cmap="viridis",
        clim=clim,
        show_edges=grid.n_cells <= 5000,
        scalar_bar_args={
            "title": name,
            "vertical": False,
            "position_x": 0.3,
            "position_y": 0.02,
            "width": 0.4,
            "height": 0.08,
        },
    )
    if title:
        plotter.add_text(title, font_size=12)
    plotter.view_xy()
    plotter.camera.tight(padding=0.18)
    path = Path(path)
    plotter.screenshot(str(path))
    plotter.close()
    return path
