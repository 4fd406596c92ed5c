"""Gmsh channel meshes for granular column collapses, imported into DOLFINx.

Two channel geometries (DESIGN.md §1, §4), each with the same facet tags (:data:`TAGS`):

* the **flat channel**, the rectangle ``[0, length] × [0, height]``;
* the **sloped channel**, an inclined reach from the left wall's foot ``(0, rise)`` down to
  ``(slope_length, 0)``, ``rise = slope_length · tan(slope)``, then a horizontal run-out bed to
  ``(length, 0)``; vertical walls at ``x = 0`` and ``x = length`` and a flat top at
  ``y = rise + height``.

Three kinds of mesh:

* ``"quad"``: structured (transfinite, recombined) quadrilaterals, ``nx = round(length / h)``
  columns and ``ny = round(height / h)`` rows on the flat channel, so that the staggered
  finite-volume grid of :mod:`femgran.fv` with the same Δx coincides with it;
* ``"tri"``: the same transfinite structure, each quadrilateral split into two triangles;
* ``"unstructured"``: frontal-Delaunay triangles, cell size ``h / refine`` near the bed and
  in the column region, ``h`` elsewhere.

The sloped channel's structured meshes are two transfinite patches, the trapezoid over the
reach and the rectangle over the run-out, sharing the vertical line ``x = slope_length``.

The gmsh model is built on one rank only and distributed by
:func:`dolfinx.io.gmsh.model_to_mesh`; :func:`mesh_report` and :func:`write_mesh` are collective.
``meshes/channel.geo`` is the same builder in gmsh's own language (kept equal by a test).
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dolfinx
import dolfinx.io
import dolfinx.io.gmsh
import dolfinx.mesh
import numpy as np
from dolfinx.mesh import CellType, Mesh
from mpi4py import MPI

__all__ = [
    "CELL_TAG",
    "KINDS",
    "TAGS",
    "ChannelSpec",
    "build_gmsh_model",
    "cell_quality",
    "channel_area",
    "channel_spec",
    "create_mesh",
    "describe",
    "facet_lengths",
    "gmsh_session",
    "mesh_report",
    "structured_counts",
    "write_mesh",
]

TAGS: dict[str, int] = {"bottom": 1, "right": 2, "top": 3, "left": 4, "slope_bed": 5}
"""Facet tags of the channel walls; ``slope_bed`` exists only on the sloped channel."""

CELL_TAG: int = 1
"""Tag of the cell group ``"channel"`` (every cell)."""

KINDS: tuple[str, ...] = ("quad", "tri", "unstructured")
"""Mesh kinds :class:`ChannelSpec` accepts."""

_MODEL = "femgran-channel"  # gmsh model name create_mesh uses; unlikely to clash with a caller's
_MAX_SLOPE_DEG = 60.0  # steeper reaches are beyond the scenes femgran targets, and tan blows up


@dataclass(frozen=True)
class ChannelSpec:
    """Geometry and resolution of a channel mesh.

    Attributes:
        length: Horizontal extent of the channel, x from 0 to ``length`` (m).
        height: Height of the channel above its bed (m); on the sloped channel, above the
            lowest bed point, the top being flat at ``y = rise + height``.
        h: Target cell size (m).
        kind: ``"quad"`` (structured quadrilaterals), ``"tri"`` (structured triangles) or
            ``"unstructured"`` (frontal-Delaunay triangles).
        slope: Angle of the inclined reach (degrees); 0 gives the flat rectangular channel and
            ``slope_length`` is then ignored.
        slope_length: Horizontal extent of the inclined reach at the upstream (x = 0) end (m);
            the rest of the bed is a horizontal run-out.
        refine: Refinement factor >= 1; in ``"unstructured"`` meshes the cell size near the bed
            and in the column region is ``h / refine``. Ignored by structured kinds.
        column_x0: Column length (m): the refined region is x in ``[0, column_x0]``.
        column_h0: Column height above the bed (m), for the refined region.
        column_start: x of the column's upstream end (m); the column ``[column_start,
            column_x0]`` × ``[b(x), b(x) + column_h0]`` (b the bed) is followed by the edges
            of an unstructured mesh (:func:`_conforming_column`).
    """

    length: float
    height: float
    h: float
    kind: str = "quad"
    slope: float = 0.0
    slope_length: float = 0.0
    refine: float = 1.0
    column_x0: float = 0.0
    column_h0: float = 0.0
    column_start: float = 0.0

    @property
    def sloped(self) -> bool:
        """Whether the channel has an inclined reach (``slope > 0``)."""
        return self.slope > 0.0

    @property
    def rise(self) -> float:
        """Height of the left wall's foot above the run-out bed (m); 0 when flat."""
        if not self.sloped:
            return 0.0
        return self.slope_length * math.tan(math.radians(self.slope))

    @property
    def top(self) -> float:
        """Height of the flat top, ``rise + height`` (m)."""
        return self.rise + self.height

    def validate(self) -> None:
        """Check every field against its allowed range.

        Raises:
            ValueError: Naming the first offending field (``geometry.<field>``), the allowed
                range and the value given.
        """

        def fail(field: str, rule: str, value: Any) -> None:
            raise ValueError(f"geometry.{field}: {rule}, got {value!r}")

        for field in (
            "length",
            "height",
            "h",
            "slope",
            "slope_length",
            "refine",
            "column_x0",
            "column_h0",
            "column_start",
        ):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                fail(field, "must be a number", value)
            if not math.isfinite(value):
                fail(field, "must be finite", value)
        if self.length <= 0.0:
            fail("length", "must be > 0 m", self.length)
        if self.height <= 0.0:
            fail("height", "must be > 0 m", self.height)
        if not 0.0 < self.h < min(self.height, self.length):
            fail("h", "must be > 0 m and < height and < length", self.h)
        if self.kind not in KINDS:
            fail("kind", f"must be one of {', '.join(map(repr, KINDS))}", self.kind)
        if not 0.0 <= self.slope <= _MAX_SLOPE_DEG:
            fail("slope", f"must be >= 0 deg and <= {_MAX_SLOPE_DEG:g} deg", self.slope)
        if self.sloped:
            # A reach shorter than a cell cannot be meshed with its own patch, and a reach
            # over the whole length would leave no run-out (and no "bottom" facets).
            if not self.h <= self.slope_length <= self.length - self.h:
                fail(
                    "slope_length",
                    "must be >= h and <= length - h when slope > 0 (m)",
                    self.slope_length,
                )
        elif not 0.0 <= self.slope_length <= self.length:
            fail("slope_length", "must be >= 0 m and <= length", self.slope_length)
        if self.refine < 1.0:
            fail("refine", "must be >= 1", self.refine)
        if not 0.0 <= self.column_x0 <= self.length:
            fail("column_x0", "must be >= 0 m and <= length", self.column_x0)
        if not 0.0 <= self.column_h0 <= self.height:
            fail("column_h0", "must be >= 0 m and <= height", self.column_h0)
        if not 0.0 <= self.column_start <= self.column_x0:
            fail("column_start", "must be >= 0 m and <= column_x0", self.column_start)


def _cells_along(extent: float, h: float) -> int:
    """Number of cells of size about ``h`` along ``extent``, rounded half up, at least 1.

    Half up rather than Python's half to even, so that ``meshes/channel.geo`` (gmsh's
    ``Floor(x + 0.5)``) gives the same count.
    """
    return max(1, math.floor(extent / h + 0.5))


def structured_counts(spec: ChannelSpec) -> dict[str, int]:
    """Cell counts of the transfinite patches of a ``"quad"`` or ``"tri"`` mesh.

    Args:
        spec: The channel.

    Returns:
        ``nx`` (cells along the whole bed; ``round(length / h)`` on the flat channel, halves
        rounded up), ``ny`` (cells across the channel, ``round((rise + height) / h)``) and, on the
        sloped channel, ``nx_slope`` and ``nx_runout`` (cells along the reach and the run-out).
    """
    ny = _cells_along(spec.top, spec.h)
    if not spec.sloped:
        return {"nx": _cells_along(spec.length, spec.h), "ny": ny}
    nx_slope = _cells_along(spec.slope_length, spec.h)
    nx_runout = _cells_along(spec.length - spec.slope_length, spec.h)
    return {"nx": nx_slope + nx_runout, "ny": ny, "nx_slope": nx_slope, "nx_runout": nx_runout}


def channel_area(spec: ChannelSpec) -> float:
    """Exact area of the channel (m²): the rectangle minus the triangle under the reach."""
    return spec.length * spec.top - 0.5 * spec.slope_length * spec.rise


def facet_lengths(spec: ChannelSpec) -> dict[str, float]:
    """Exact length of each tagged wall (m), keyed like :data:`TAGS`."""
    lengths = {
        "bottom": spec.length - (spec.slope_length if spec.sloped else 0.0),
        "right": spec.top,
        "top": spec.length,
        "left": spec.height,
    }
    if spec.sloped:
        lengths["slope_bed"] = spec.slope_length / math.cos(math.radians(spec.slope))
    return lengths


def build_gmsh_model(spec: ChannelSpec, name: str = "channel") -> None:
    """Build and mesh the channel in a new model of the running gmsh session.

    The caller has initialised gmsh and finalises it. Physical groups: curves named like
    the keys of :data:`TAGS` with those tags, the surface ``"channel"`` with tag
    :data:`CELL_TAG`. ``meshes/channel.geo`` mirrors this function entity by entity.

    Args:
        spec: The channel; validated here.
        name: Name of the gmsh model to add.

    Raises:
        ValueError: If ``spec`` is invalid.
    """
    import gmsh

    spec.validate()
    gmsh.model.add(name)
    geo = gmsh.model.geo
    length, top, rise, sl = spec.length, spec.top, spec.rise, spec.slope_length
    structured = spec.kind != "unstructured"

    # Counter-clockwise from the foot of the left wall, so that the surfaces have outward
    # normals along +z and the bed comes first (the .geo file uses the same numbering).
    embedded: list[int] = []
    if _conforming_column(spec):
        surfaces, slope_bed, bottom, right, top_lines, left, embedded = _with_column(spec)
    elif not spec.sloped:
        p = [
            geo.addPoint(0.0, 0.0, 0.0),
            geo.addPoint(length, 0.0, 0.0),
            geo.addPoint(length, top, 0.0),
            geo.addPoint(0.0, top, 0.0),
        ]
        bottom = [geo.addLine(p[0], p[1])]
        right = [geo.addLine(p[1], p[2])]
        top_lines = [geo.addLine(p[2], p[3])]
        left = [geo.addLine(p[3], p[0])]
        slope_bed: list[int] = []
        surfaces = [geo.addPlaneSurface([geo.addCurveLoop(bottom + right + top_lines + left)])]
    else:
        p = [
            geo.addPoint(0.0, rise, 0.0),
            geo.addPoint(sl, 0.0, 0.0),
            geo.addPoint(length, 0.0, 0.0),
            geo.addPoint(length, top, 0.0),
            geo.addPoint(sl, top, 0.0),
            geo.addPoint(0.0, top, 0.0),
        ]
        slope_bed = [geo.addLine(p[0], p[1])]
        bottom = [geo.addLine(p[1], p[2])]
        right = [geo.addLine(p[2], p[3])]
        top_lines = [geo.addLine(p[3], p[4]), geo.addLine(p[4], p[5])]
        left = [geo.addLine(p[5], p[0])]
        if structured:
            # Two four-cornered patches, so that each can be transfinite.
            divide = geo.addLine(p[1], p[4])
            loop_reach = geo.addCurveLoop([slope_bed[0], divide, top_lines[1], left[0]])
            loop_runout = geo.addCurveLoop([bottom[0], right[0], top_lines[0], -divide])
            surfaces = [geo.addPlaneSurface([loop_reach]), geo.addPlaneSurface([loop_runout])]
        else:
            loop = geo.addCurveLoop(slope_bed + bottom + right + top_lines + left)
            surfaces = [geo.addPlaneSurface([loop])]

    if structured:
        counts = structured_counts(spec)
        ny = counts["ny"]
        if not spec.sloped:
            for line in bottom + top_lines:
                geo.mesh.setTransfiniteCurve(line, counts["nx"] + 1)
            for line in right + left:
                geo.mesh.setTransfiniteCurve(line, ny + 1)
        else:
            for line in slope_bed + top_lines[1:]:
                geo.mesh.setTransfiniteCurve(line, counts["nx_slope"] + 1)
            for line in bottom + top_lines[:1]:
                geo.mesh.setTransfiniteCurve(line, counts["nx_runout"] + 1)
            # The left wall is lower than the dividing line, so its rows are thinner: the
            # transfinite patch needs the same count on opposite sides.
            for line in right + left + [divide]:
                geo.mesh.setTransfiniteCurve(line, ny + 1)
        for surface in surfaces:
            geo.mesh.setTransfiniteSurface(surface)
            if spec.kind == "quad":
                geo.mesh.setRecombine(2, surface)

    for key, lines in (
        ("bottom", bottom),
        ("right", right),
        ("top", top_lines),
        ("left", left),
        ("slope_bed", slope_bed),
    ):
        if lines:
            geo.addPhysicalGroup(1, lines, TAGS[key], name=key)
    geo.addPhysicalGroup(2, surfaces, CELL_TAG, name="channel")
    geo.synchronize()
    if embedded:
        gmsh.model.mesh.embed(1, embedded, 2, surfaces[0])

    if not structured:
        _size_field(spec, bed=slope_bed + bottom)
        gmsh.option.setNumber("Mesh.Algorithm", 6)  # frontal-Delaunay
    gmsh.model.mesh.generate(2)


def _conforming_column(spec: ChannelSpec) -> bool:
    """Whether an unstructured mesh follows the column's outline (embedded edges).

    The column ``[column_start, column_x0]`` × ``[b(x), b(x) + column_h0]`` (b the bed; on the
    sloped channel only a column on the reach, ``column_x0 < slope_length``) is then a union
    of cells: the FEM's DG0 column has no cut cells, so a packed layer's surface is flat.
    """
    if spec.kind != "unstructured" or spec.column_x0 <= spec.column_start:
        return False
    if not 0.0 < spec.column_h0 < spec.height:
        return False
    return not spec.sloped or spec.column_x0 < spec.slope_length


def _with_column(spec: ChannelSpec):
    """The channel's entities with the column outline embedded (:func:`_conforming_column`).

    The boundary is built counter-clockwise from the left wall's foot, split at the column's
    corners that lie on it; then the column's inner corners and its upstream face, top and
    downstream face. ``meshes/channel.geo`` builds the same entities in the same order.
    Returns (surfaces, slope_bed, bottom, right, top, left, embedded curves).
    """
    import gmsh

    geo = gmsh.model.geo
    length, top, rise, sl = spec.length, spec.top, spec.rise, spec.slope_length
    xs, xe, h0 = spec.column_start, spec.column_x0, spec.column_h0
    end = sl if spec.sloped else length  # the end of the bed the column stands on

    def bed(x: float) -> float:
        return rise * (1.0 - x / sl) if spec.sloped else 0.0

    first = "slope_bed" if spec.sloped else "bottom"
    ring: list[tuple[float, float, str]] = [(0.0, rise, first)]  # point, group of next line
    corners = {}
    if xs > 0.0:
        corners["A"] = len(ring)
        ring.append((xs, bed(xs), first))
    if xe < end:
        corners["B"] = len(ring)
        ring.append((xe, bed(xe), first))
    if spec.sloped:
        ring.append((sl, 0.0, "bottom"))
    ring.append((length, 0.0, "right"))
    if xe >= end:
        corners["D"] = len(ring)
        ring.append((length, h0, "right"))
    ring.append((length, top, "top"))
    if spec.sloped:
        ring.append((sl, top, "top"))
    ring.append((0.0, top, "left"))
    if xs == 0.0:
        corners["C"] = len(ring)
        ring.append((0.0, rise + h0, "left"))
    tags = [geo.addPoint(x, y, 0.0) for x, y, _ in ring]
    point = {key: tags[k] for key, k in corners.items()}
    if xs > 0.0:
        point["C"] = geo.addPoint(xs, bed(xs) + h0, 0.0)
    if xe < end:
        point["D"] = geo.addPoint(xe, bed(xe) + h0, 0.0)
    groups: dict[str, list[int]] = {k: [] for k in ("slope_bed", "bottom", "right", "top",
                                                     "left")}
    lines = []
    for k, (_, _, group) in enumerate(ring):
        line = geo.addLine(tags[k], tags[(k + 1) % len(ring)])
        lines.append(line)
        groups[group].append(line)
    embedded = []
    if xs > 0.0:
        embedded.append(geo.addLine(point["A"], point["C"]))  # upstream face
    embedded.append(geo.addLine(point["C"], point["D"]))  # top
    if xe < end:
        embedded.append(geo.addLine(point["D"], point["B"]))  # downstream face
    surfaces = [geo.addPlaneSurface([geo.addCurveLoop(lines)])]
    return (surfaces, groups["slope_bed"], groups["bottom"], groups["right"], groups["top"],
            groups["left"], embedded)


def _size_field(spec: ChannelSpec, bed: list[int]) -> None:
    """Background size field of an unstructured mesh: ``h / refine`` near the bed and column.

    Cells within ``h`` of the bed are ``h / refine`` and grow linearly to ``h`` at ``4 h``;
    the column box ``[0, column_x0] × [0, rise + column_h0]`` is ``h / refine`` with a
    transition layer of ``4 h``. Point and curvature sizes are switched off so that the field
    alone decides.
    """
    import gmsh

    field = gmsh.model.mesh.field
    fine = spec.h / spec.refine
    lengths = facet_lengths(spec)
    bed_length = lengths["bottom"] + lengths.get("slope_bed", 0.0)
    # Fixed field tags, the same as in meshes/channel.geo.
    distance = field.add("Distance", 1)
    field.setNumbers(distance, "CurvesList", bed)
    # Sample the bed at half the fine size so the distance is accurate where it matters.
    field.setNumber(distance, "Sampling", math.ceil(2.0 * bed_length / fine) + 1)
    threshold = field.add("Threshold", 2)
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", fine)
    field.setNumber(threshold, "SizeMax", spec.h)
    field.setNumber(threshold, "DistMin", spec.h)
    field.setNumber(threshold, "DistMax", 4.0 * spec.h)
    fields = [threshold]
    if spec.column_x0 > 0.0 and spec.column_h0 > 0.0:
        box = field.add("Box", 3)
        field.setNumber(box, "VIn", fine)
        field.setNumber(box, "VOut", spec.h)
        field.setNumber(box, "XMin", 0.0)
        field.setNumber(box, "XMax", spec.column_x0)
        field.setNumber(box, "YMin", 0.0)
        field.setNumber(box, "YMax", spec.rise + spec.column_h0)
        field.setNumber(box, "Thickness", 4.0 * spec.h)
        fields.append(box)
    smallest = field.add("Min", 4)
    field.setNumbers(smallest, "FieldsList", fields)
    field.setAsBackgroundMesh(smallest)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)


@contextlib.contextmanager
def gmsh_session(name: str = "channel") -> Iterator[None]:
    """Run a quiet gmsh session, finalised even when the body raises.

    If gmsh is already running (a caller's own session), it is left running: the model this
    session adds under ``name`` is removed afterwards, the caller's current model and terminal
    option are restored (mesh options the body sets, e.g. ``Mesh.Algorithm``, stay set).

    Args:
        name: Name of the model the body will add (removed on exit of a borrowed session).
    """
    import gmsh

    owned = not gmsh.isInitialized()
    if owned:
        # Not interruptible: gmsh would otherwise replace Python's SIGINT handler.
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    else:
        current = gmsh.model.getCurrent()
    terminal = gmsh.option.getNumber("General.Terminal")
    gmsh.option.setNumber("General.Terminal", 0)
    try:
        yield
    finally:
        if owned:
            gmsh.finalize()
        else:
            with contextlib.suppress(Exception):  # the body may have failed before adding it
                gmsh.model.setCurrent(name)
                gmsh.model.remove()
            with contextlib.suppress(Exception):
                gmsh.model.setCurrent(current)
            gmsh.option.setNumber("General.Terminal", terminal)


def create_mesh(
    spec: ChannelSpec,
    comm: MPI.Comm = MPI.COMM_WORLD,
    msh_path: Path | str | None = None,
    ghost_mode: dolfinx.mesh.GhostMode | None = None,
) -> dolfinx.io.gmsh.MeshData:
    """Build the channel with gmsh on rank 0 and distribute it over ``comm``.

    Collective. gmsh runs quietly on rank 0 only (initialised and finalised here); an error
    there is raised on every rank, so no rank is left waiting.

    Args:
        spec: The channel; validated on every rank before any gmsh call.
        comm: Communicator of the mesh.
        msh_path: If given, rank 0 also writes the gmsh model to this ``.msh`` file.
        ghost_mode: Ghost cells of the distributed mesh (DOLFINx's default, none, when not
            given); forms with interior-facet integrals need ``GhostMode.shared_facet``.

    Returns:
        The DOLFINx mesh data: ``mesh`` (2D, gdim 2), ``cell_tags`` (all :data:`CELL_TAG`),
        ``facet_tags`` (:data:`TAGS`) and the physical group names.

    Raises:
        ValueError: If ``spec`` is invalid.
        RuntimeError: If gmsh fails on rank 0 (on the other ranks; rank 0 re-raises gmsh's
            own error).
    """
    spec.validate()
    root = 0
    with gmsh_session(_MODEL) if comm.rank == root else contextlib.nullcontext():
        error: BaseException | None = None
        model = None
        if comm.rank == root:
            import gmsh

            model = gmsh.model
            try:
                build_gmsh_model(spec, name=_MODEL)
                if msh_path is not None:
                    Path(msh_path).parent.mkdir(parents=True, exist_ok=True)
                    gmsh.write(str(msh_path))
            except Exception as exc:  # re-raised below, after the other ranks have heard
                error = exc
        message = comm.bcast(
            None if error is None else f"{type(error).__name__}: {error}", root=root
        )
        if error is not None:
            raise error
        if message is not None:
            raise RuntimeError(f"gmsh failed on rank {root}: {message}")
        if ghost_mode is None:
            return dolfinx.io.gmsh.model_to_mesh(model, comm, root, gdim=2)
        partitioner = dolfinx.mesh.create_cell_partitioner(ghost_mode, 2)
        return dolfinx.io.gmsh.model_to_mesh(model, comm, root, gdim=2, partitioner=partitioner)


def _owned(mesh: Mesh, dim: int) -> np.ndarray:
    """Local indices of the entities of dimension ``dim`` this rank owns."""
    mesh.topology.create_entities(dim)
    return np.arange(mesh.topology.index_map(dim).size_local, dtype=np.int32)


def _cell_coordinates(mesh: Mesh) -> np.ndarray:
    """Vertex coordinates of the owned cells, shape (cells, vertices, 2), DOLFINx order (m)."""
    cells = _owned(mesh, mesh.topology.dim)
    dofs = mesh.geometry.dofmaps[0][cells]
    return mesh.geometry.x[dofs][:, :, :2]


def cell_quality(mesh: Mesh) -> np.ndarray:
    """Shape quality of each owned cell, 1 for the ideal shape, 0 for a degenerate cell.

    Triangles: the normalised radius ratio ``2 r / R`` of the inscribed and circumscribed
    circles (1 for equilateral; 0.83 for the right isosceles triangles of a ``"tri"`` mesh).
    Quadrilaterals: the scaled Jacobian, the smallest over the four corners of
    ``(e1 × e2) / (|e1| |e2|)`` for the two edges meeting there (1 for rectangles, ``cos``
    of the shear angle for parallelograms, <= 0 for non-convex cells).

    Args:
        mesh: A first-order triangle or quadrilateral mesh.

    Returns:
        One value per owned cell.
    """
    x = _cell_coordinates(mesh)
    if mesh.topology.cell_type == CellType.triangle:
        a = np.linalg.norm(x[:, 1] - x[:, 2], axis=1)
        b = np.linalg.norm(x[:, 2] - x[:, 0], axis=1)
        c = np.linalg.norm(x[:, 0] - x[:, 1], axis=1)
        e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        s = 0.5 * (a + b + c)
        # r = A / s, R = a b c / (4 A)  =>  2 r / R = 8 A² / (s a b c)
        return 8.0 * area**2 / (s * a * b * c)
    if mesh.topology.cell_type == CellType.quadrilateral:
        # DOLFINx numbers quadrilateral vertices as a tensor product; 0, 1, 3, 2 goes round.
        ring = x[:, [0, 1, 3, 2]]
        prev_edge = np.roll(ring, 1, axis=1) - ring
        next_edge = np.roll(ring, -1, axis=1) - ring
        cross = next_edge[..., 0] * prev_edge[..., 1] - next_edge[..., 1] * prev_edge[..., 0]
        scaled = cross / (np.linalg.norm(prev_edge, axis=2) * np.linalg.norm(next_edge, axis=2))
        # The ring may run clockwise (reflected cells are valid in DOLFINx): orient by the sum.
        orientation = np.sign(cross.sum(axis=1))
        return (scaled * orientation[:, None]).min(axis=1)
    raise ValueError(f"cell quality: unsupported cell type {mesh.topology.cell_type.name}")


def mesh_report(mesh: Mesh) -> dict[str, Any]:
    """Global size and quality figures of a mesh, identical on every rank (collective).

    Args:
        mesh: A first-order triangle or quadrilateral mesh.

    Returns:
        ``cell_type``, ``cells`` and ``vertices`` (global counts), ``h_min`` / ``h_max`` (the
        shortest and longest cell edge, m: comparable with the target size ``h``),
        ``diameter_min`` / ``diameter_max`` (:meth:`dolfinx.mesh.Mesh.h` over the cells, the
        largest vertex-to-vertex distance in a cell, m), ``quality_min`` / ``quality_mean``
        (:func:`cell_quality`), ``quality_measure`` and ``area`` (m²).
    """
    comm = mesh.comm
    tdim = mesh.topology.dim
    cells = _owned(mesh, tdim)
    edges = _owned(mesh, 1)
    edge_lengths = mesh.h(1, edges)
    diameters = mesh.h(tdim, cells)
    quality = cell_quality(mesh)
    x = _cell_coordinates(mesh)
    if mesh.topology.cell_type == CellType.quadrilateral:
        x = x[:, [0, 1, 3, 2]]
    # Shoelace formula; exact for the straight-sided cells gmsh makes here.
    area = (
        0.5
        * np.abs(
            (
                x[..., 0] * np.roll(x[..., 1], -1, axis=1)
                - np.roll(x[..., 0], -1, axis=1) * x[..., 1]
            ).sum(axis=1)
        ).sum()
    )

    def reduce(values: np.ndarray, op: MPI.Op) -> float:
        # A rank may own no cells (or no edges) on a small mesh: it must not win the reduction.
        empty, local_op = (math.inf, np.min) if op == MPI.MIN else (-math.inf, np.max)
        local = float(local_op(values)) if values.size else empty
        return float(comm.allreduce(local, op=op))

    n_cells = mesh.topology.index_map(tdim).size_global
    measure = (
        "radius ratio 2r/R" if mesh.topology.cell_type == CellType.triangle else "scaled Jacobian"
    )
    return {
        "cell_type": mesh.topology.cell_type.name,
        "cells": int(n_cells),
        "vertices": int(mesh.topology.index_map(0).size_global),
        "h_min": reduce(edge_lengths, MPI.MIN),
        "h_max": reduce(edge_lengths, MPI.MAX),
        "diameter_min": reduce(diameters, MPI.MIN),
        "diameter_max": reduce(diameters, MPI.MAX),
        "quality_min": reduce(quality, MPI.MIN),
        "quality_mean": float(comm.allreduce(float(quality.sum()), op=MPI.SUM)) / n_cells,
        "quality_measure": measure,
        "area": float(comm.allreduce(float(area), op=MPI.SUM)),
    }


def describe(report: dict[str, Any]) -> str:
    """Short human summary of a :func:`mesh_report`.

    Args:
        report: What :func:`mesh_report` returned.

    Returns:
        Two lines, for a 0.3 m × 0.1 m ``"quad"`` channel with h = 1 cm::

            300 quadrilateral cells, 341 vertices, edges 0.01-0.01 m (diameters 0.0141-0.0141 m)
            quality (scaled Jacobian, 1 = ideal): min 1.000, mean 1.000
    """
    return (
        f"{report['cells']} {report['cell_type']} cells, {report['vertices']} vertices, "
        f"edges {report['h_min']:.3g}-{report['h_max']:.3g} m "
        f"(diameters {report['diameter_min']:.3g}-{report['diameter_max']:.3g} m)\n"
        f"quality ({report['quality_measure']}, 1 = ideal): "
        f"min {report['quality_min']:.3f}, mean {report['quality_mean']:.3f}"
    )


def write_mesh(meshdata: Any, path: Path | str) -> Path:
    """Write a mesh with its cell and facet tags to XDMF for ParaView (collective).

    The XDMF file holds three grids: ``mesh``, ``cell_tags`` and ``facet_tags``; the heavy
    data sit beside it in an ``.h5`` file of the same stem. DOLFINx reads it back with
    :class:`dolfinx.io.XDMFFile` (``read_mesh(name="mesh")``, ``read_meshtags``); in ParaView
    open it with the XDMF reader and colour the ``facet_tags`` block by its values.

    Args:
        meshdata: Anything with ``mesh``, ``cell_tags`` and ``facet_tags`` (e.g. what
            :func:`create_mesh` returns); tags may be ``None``. Their names are set to
            ``"cell_tags"`` and ``"facet_tags"``.
        path: Target file; the suffix is set to ``.xdmf``.

    Returns:
        The path of the ``.xdmf`` file written.
    """
    path = Path(path).with_suffix(".xdmf")
    mesh = meshdata.mesh
    comm = mesh.comm
    if comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    tdim = mesh.topology.dim
    # Facet tags are written with their cell-local numbering, which needs facet-cell links.
    mesh.topology.create_connectivity(tdim - 1, tdim)
    with dolfinx.io.XDMFFile(comm, path, "w") as xdmf:
        xdmf.write_mesh(mesh)
        for tags, name in ((meshdata.cell_tags, "cell_tags"), (meshdata.facet_tags, "facet_tags")):
            if tags is not None:
                tags.name = name
                xdmf.write_meshtags(tags, mesh.geometry)
    if comm.rank == 0:
        _inline_geometry(path)
    comm.barrier()
    return path


_GEOMETRY = re.compile(r"<Geometry\b.*?</Geometry>", re.DOTALL)
_GEOMETRY_INCLUDE = re.compile(
    r'<xi:include\s+xpointer="xpointer\(/Xdmf/Domain/Grid/Geometry\)"\s*/>'
)


def _inline_geometry(path: Path) -> None:
    """Replace the tag grids' XInclude of the mesh geometry by a copy of its XML element.

    DOLFINx points the tag grids at the mesh's ``<Geometry>`` with ``xi:include``, which VTK's
    XDMF reader (ParaView's "XDMF Reader") does not resolve: it crashes. The copy refers to
    the same HDF5 dataset, so nothing is duplicated on disk and DOLFINx reads the file as
    before.
    """
    text = path.read_text()
    geometry = _GEOMETRY.search(text)
    if geometry is not None:
        text = _GEOMETRY_INCLUDE.sub(lambda _: geometry.group(0), text)
        path.write_text(text)


def channel_spec(scene: Any, h: float | None = None) -> ChannelSpec:
    """The FEM channel mesh of a validated scene (``numerics.fem.h`` unless ``h`` is given).

    The refined region of an unstructured mesh is the initial column, ``[0, x_start + x0]`` by
    ``h0`` above the bed.
    """
    g = scene.geometry
    spec = ChannelSpec(
        length=g.length,
        height=g.height,
        h=scene.numerics.fem.h if h is None else h,
        kind=g.mesh,
        slope=g.slope,
        slope_length=g.slope_length if g.slope > 0 else 0.0,
        refine=g.refine,
        column_x0=min(scene.initial.x_start + scene.x0, g.length),
        column_h0=min(scene.h0, g.height),
        # a lifted cloud (y_start > 0) is not followed: column_start = column_x0 switches it off
        column_start=min(scene.initial.x_start if scene.initial.y_start == 0
                         else scene.initial.x_start + scene.x0, g.length),
    )
    spec.validate()
    return spec
