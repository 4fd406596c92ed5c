"""The FEM channel mesh: :mod:`femgran.meshing`'s gmsh channel, distributed with shared facets.

The FEM scheme integrates over interior facets (``dS``: donor-cell fluxes, the packing operator,
the transverse momentum fluxes), so a facet on a process boundary must see both of its cells:
the mesh is distributed with ``GhostMode.shared_facet``. On one rank it is the plain mesh.

A scene's ``geometry.rotation`` θ turns the whole channel about the origin once it is built
(:func:`rotation_matrix`): the same physical problem in a lab frame turned by θ (the solver
rotates gravity with it). Everything that reads the structured grid — the column bins, the
overburden rows, the corner cell, the initial column, the diagnostics — then works in the
channel's own coordinates Rᵀx (:func:`channel_coordinates`).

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

__all__ = ["ColumnBins", "channel_coordinates", "channel_mesh", "rotation_matrix"]


def rotation_matrix(degrees: float) -> np.ndarray:
    """R(θ), the 2 × 2 rotation by θ (deg, counter-clockwise): lab = R · channel."""
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def channel_coordinates(x: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Channel coordinates Rᵀx of lab points ``x`` (rows (x, y) or (x, y, z); m), shape (n, 2)."""
    return np.asarray(x)[:, :2] @ frame


def channel_mesh(spec: meshing.ChannelSpec, comm: MPI.Comm, rotation: float = 0.0
                 ) -> dolfinx.io.gmsh.MeshData:
    """The channel of ``spec`` distributed with shared-facet ghosts (collective).

    Args:
        spec: The channel (validated by :func:`femgran.meshing.create_mesh`).
        comm: Communicator of the mesh.
        rotation: ``geometry.rotation`` θ (deg): the node coordinates x are replaced by R(θ)x
            before anything uses them (the facet tags are topological and stay right).

    Returns:
        DOLFINx mesh data with ``mesh`` and ``facet_tags`` (:data:`femgran.meshing.TAGS`).
    """
    data = meshing.create_mesh(spec, comm, ghost_mode=dolfinx.mesh.GhostMode.shared_facet)
    if rotation != 0.0:
        x = data.mesh.geometry.x  # owned and ghost nodes: the rotation is local to each rank
        x[:, :2] = x[:, :2] @ rotation_matrix(rotation).T
    return data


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
