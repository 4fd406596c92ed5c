"""ParaView output of the FEM fields: a VTX (ADIOS2 BP4) time series, ``fields.bp``.

c and the packing pressure are written as they are (DQ0: one value per cell); the velocity is
its cell-centre value, the RTCF1 field interpolated into DQ0 vectors (the mean of the normal
velocities of opposite facets, as the FV writer averages its face velocities). Open
``fields.bp`` in ParaView with the ADIOS2 VTX reader.
"""

from __future__ import annotations

from pathlib import Path

from dolfinx import fem
from dolfinx.io import VTXWriter

__all__ = ["FEMParaView"]


class FEMParaView:
    """Writes c, p_solid and u_solid at every call of :meth:`write` (collective)."""

    def __init__(self, solver, out: Path):
        W = fem.functionspace(solver.mesh, ("DQ", 0, (2,)))
        self.velocity = fem.Function(W, name="u_solid")
        self.path = Path(out) / "fields.bp"
        self.writer = VTXWriter(solver.comm, self.path, [solver.c, solver.p, self.velocity],
                                engine="BP4")

    def write(self, solver) -> None:
        """Append the current state at time ``solver.t``."""
        self.velocity.interpolate(solver.u)
        self.writer.write(solver.t)

    def close(self) -> None:
        """Close the ADIOS2 file."""
        self.writer.close()
