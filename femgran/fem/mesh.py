"""The FEM channel mesh: :mod:`femgran.meshing`'s gmsh channel, distributed with shared facets.

The FEM scheme integrates over interior facets (``dS``: donor-cell fluxes, the packing operator,
the transverse momentum fluxes), so a facet on a process boundary must see both of its cells.
:func:`femgran.meshing.create_mesh` distributes without ghost cells (DOLFINx's default), so
this module builds the same gmsh model (:func:`femgran.meshing.build_gmsh_model`) and
distributes it with ``GhostMode.shared_facet``. On one rank both meshes are identical.

It also holds :class:`ColumnBins`, the regular x grid on which the deposit profile
h(x) = ∫ c dy / c* is sampled.
"""

from __future__ import annotations

import contextlib
import math

import dolfinx.io.gmsh
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from femgran import meshing

__all__ = ["ColumnBins", "channel_mesh"]


def channel_mesh(spec: meshing.ChannelSpec, comm: MPI.Comm) -> dolfinx.io.gmsh.MeshData:
    """Build the channel of ``spec`` on rank 0 and distribute it with shared-facet ghosts.

    Collective. Errors raised by gmsh on rank 0 are raised on every rank, as in
    :func:`femgran.meshing.create_mesh`.

    Args:
        spec: The channel (validated here).
        comm: Communicator of the mesh.

    Returns:
        DOLFINx mesh data with ``mesh`` and ``facet_tags`` (:data:`femgran.meshing.TAGS`).
    """
    spec.validate()
    root = 0
    model_name = "femgran-fem-channel"
    session = meshing.gmsh_session(model_name) if comm.rank == root else contextlib.nullcontext()
    with session:
        error = None
        model = None
        if comm.rank == root:
            import gmsh

            model = gmsh.model
            try:
                meshing.build_gmsh_model(spec, name=model_name)
            except Exception as exc:  # re-raised below, after the other ranks have heard
                error = exc
        message = comm.bcast(None if error is None else f"{type(error).__name__}: {error}", root)
        if error is not None:
            raise error
        if message is not None:
            raise RuntimeError(f"gmsh failed on rank {root}: {message}")
        partitioner = dolfinx.mesh.create_cell_partitioner(dolfinx.mesh.GhostMode.shared_facet, 2)
        return dolfinx.io.gmsh.model_to_mesh(model, comm, root, gdim=2, partitioner=partitioner)


class ColumnBins:
    """Cells binned by the x of their centre on a regular grid of spacing ≈ h.

    On the structured quadrilateral channel the bins are the mesh columns, so that the profile
    equals the finite-volume one, Σ_column c Δy / c*.

    Args:
        length: Channel length (m).
        h: Target spacing (m); the grid has ``round(length / h)`` bins.
        x_centre: x of the centres of the cells this rank owns (m).
        comm: Communicator over which the profile is summed.
    """

    def __init__(self, length: float, h: float, x_centre: np.ndarray, comm: MPI.Comm):
        self.n = max(1, math.floor(length / h + 0.5))
        self.dx = length / self.n
        self.x = (np.arange(self.n) + 0.5) * self.dx
        self.index = np.clip((x_centre / self.dx).astype(np.int64), 0, self.n - 1)
        self.comm = comm

    def integrate(self, values: np.ndarray) -> np.ndarray:
        """Sum of ``values`` (one per owned cell) in each bin, over all ranks."""
        local = np.bincount(self.index, weights=values, minlength=self.n)
        out = np.empty_like(local)
        self.comm.Allreduce(local, out, op=MPI.SUM)
        return out
