"""What ``make demo`` produces until a solver runs the collapse: the default scene's initial state.

The scene is validated, its channel meshed with gmsh, the initial volume fraction of every
species sampled cell-wise (DG0, the space the FEM scheme transports c in) and written for
ParaView (XDMF with the facet tags, and VTX), with a PNG picture rendered off-screen.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from femgran.scene import Scene

__all__ = ["initial_state"]


def initial_state(scene: Scene, out: Path) -> dict[str, Path]:
    """Mesh the scene, sample its initial volume fractions and write ParaView files and a PNG.

    Args:
        scene: a validated scene.
        out: output folder (created).

    Returns:
        The written files by label (``xdmf``, ``vtx``, ``png``, ``summary``).
    """
    import dolfinx
    import ufl
    from mpi4py import MPI

    from femgran import io, meshing
    from femgran.initial import effective_species, initial_fractions

    comm = MPI.COMM_WORLD
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    md = meshing.create_mesh(meshing.channel_spec(scene), comm=comm)
    mesh = md.mesh
    V = dolfinx.fem.functionspace(mesh, ("DG", 0))
    xy = V.tabulate_dof_coordinates()
    fields = []
    for sp, c in zip(effective_species(scene), initial_fractions(scene, xy[:, 0], xy[:, 1])):
        f = dolfinx.fem.Function(V, name=f"c_{sp.name}")
        f.x.array[:] = c
        fields.append(f)
    total = dolfinx.fem.Function(V, name="c_solids")
    total.x.array[:] = np.sum([f.x.array for f in fields], axis=0)
    fields.append(total)
    paths = {
        "xdmf": io.write_fields_xdmf(out / "initial.xdmf", mesh, fields, facet_tags=md.facet_tags),
        "vtx": io.write_fields_vtx(out / "initial.bp", mesh, fields),
    }
    png = io.cell_field_png(
        out / "initial.png",
        mesh,
        total.x.array,
        "c",
        title=f"{scene.name}: initial solid volume fraction (a = {scene.aspect_ratio:g})",
        clim=(0.0, max(sp.packing for sp in scene.species)),
    )
    report = meshing.mesh_report(mesh)
    mass = [
        comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(f * ufl.dx)), op=MPI.SUM)
        for f in fields[:-1]
    ]
    if comm.rank == 0:
        paths["png"] = png
        summary = {
            "scene": scene.name,
            "x0": scene.x0,
            "h0": scene.h0,
            "aspect_ratio": scene.aspect_ratio,
            "mesh": report,
            "solid_volume_per_species_m2": mass,
            "expected_solid_volume_m2": scene.x0 * scene.h0 * scene.initial.concentration
            * scene.species[0].packing
            if scene.initial.kind == "column"
            else None,
        }
        p = out / "summary.json"
        p.write_text(json.dumps(summary, indent=2))
        paths["summary"] = p
    return paths
