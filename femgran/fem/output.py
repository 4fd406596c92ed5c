"""ParaView output of the FEM fields: a VTX (ADIOS2 BP4) time series, ``fields.bp``.

c and the packing pressure are written as they are (DQ0: one value per cell); the velocity is
its cell-centre value, the RTCF1 field interpolated into DQ0 vectors (the mean of the normal
velocities of opposite facets, as the FV writer averages its face velocities). Open
``fields.bp`` in ParaView with the ADIOS2 VTX reader. With a fluid (``physics.fluid =
"laminar"``) the fluid's cell-centre velocity ``u_fluid`` and pressure ``p_fluid`` are written
beside them; with k–ε also ``k``, ``epsilon`` and the eddy viscosity ``mu_t``. With several
species c and p are the totals, the velocity the mass-weighted mixture's, and each species'
volume fraction ``c_<name>`` is written beside them.
"""

from __future__ import annotations

from pathlib import Path

from dolfinx import fem
from dolfinx.io import VTXWriter

__all__ = ["FEMParaView"]


class FEMParaView:
    """Writes c, p_solid and u_solid (and u_fluid, p_fluid) at every :meth:`write` (collective)."""

    def __init__(self, solver, out: Path):
        W = fem.functionspace(solver.mesh, ("DQ", 0, (2,)))
        self.velocity = fem.Function(W, name="u_solid")
        fields = [solver.c, solver.p, self.velocity]
        # several species (femgran.fem.species): c and p are the totals, u the mass-weighted
        # mixture velocity; every species' c beside them
        fields += list(getattr(solver, "cs", []))
        self.fluid_velocity = None
        if getattr(solver, "fluid", None) is not None:
            self.fluid_velocity = fem.Function(W, name="u_fluid")
            fields += [self.fluid_velocity, solver.fluid.p0]
        self.mu_t = None
        if getattr(solver, "fluid", None) is not None and solver.fluid.turbulence is not None:
            tb = solver.fluid.turbulence
            self.mu_t = fem.Function(solver.Q, name="mu_t")
            fields += [tb.k, tb.epsilon, self.mu_t]
        self.path = Path(out) / "fields.bp"
        self.writer = VTXWriter(solver.comm, self.path, fields, engine="BP4")

    def write(self, solver) -> None:
        """Append the current state at time ``solver.t``."""
        self.velocity.interpolate(solver.u)
        if self.fluid_velocity is not None:
            self.fluid_velocity.interpolate(solver.fluid.u0)
        if self.mu_t is not None:
            self.mu_t.x.array[:] = solver.fluid.turbulence.eddy_viscosity(solver.c.x.array)
        self.writer.write(solver.t)

    def close(self) -> None:
        """Close the ADIOS2 file."""
        self.writer.close()
