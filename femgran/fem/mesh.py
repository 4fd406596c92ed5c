"""The FEM channel mesh: :mod:`femgran.meshing`'s gmsh channel, distributed with shared facets.

The FEM scheme integrates over interior facets (``dS``: donor-cell fluxes, the packing operator,
the transverse momentum fluxes), so a facet on a process boundary must see both of its cells:
the mesh is distributed with ``GhostMode.shared_facet``. On one rank it is the plain mesh.

It also holds :class:`ColumnBins`, the regular x grid on which the deposit profile
h(x) = ∫ c dy / c* is sampled.
"""

from __future__ import annotations

import math

import dolfinx.io.gmsh
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from femgran import meshing

__all__ = ["ColumnBins", "channel_mesh"]


def channel_mesh(spec: meshing.ChannelSpec, comm: MPI.Comm) -> dolfinx.io.gmsh.MeshData:
    """The channel of ``spec`` distributed with shared-facet ghosts (collective).

    Args:
        spec: The channel (validated by :func:`femgran.meshing.create_mesh`).
        comm: Communicator of the mesh.

    Returns:
        DOLFINx mesh data with ``mesh`` and ``facet_tags`` (:data:`femgran.meshing.TAGS`).
    """
    return meshing.create_mesh(spec, comm, ghost_mode=dolfinx.mesh.GhostMode.shared_facet)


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
