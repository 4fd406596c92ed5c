"""The FEniCSx reformulation of the thesis's mixture equations (DESIGN.md §3).

The first rungs (issue 4): a dry monodisperse scene on the structured quadrilateral channel,
with the velocity in lowest-order Raviart–Thomas (RTCF1, the staggered grid written in UFL),
c and p in DQ0, the packing switch as a pressure LCP and Coulomb friction (the thesis's
component form) as bounded link impulses, both solved with PETSc SNES VI, and donor-cell
transport of c — the scheme of :mod:`femgran.fv` step for step.

- :mod:`femgran.fem.terms`: the UFL terms (facet values, momentum transport, donor weights,
  packing operator, donor-cell fluxes);
- :mod:`femgran.fem.lcp`: bounded linear VIs (packing switch, friction) on SNES ``vinewtonrsls``;
- :mod:`femgran.fem.friction`: the link operator, link loads and the friction projection;
- :mod:`femgran.fem.solver`: :class:`FEMSolver`, the backend ``"fem"`` of :func:`femgran.run.run`;
- :mod:`femgran.fem.fluid`: the ambient fluid (the two-phase step, mirroring the FV one) and
  the fluid alone on any mesh (:class:`~femgran.fem.fluid.FractionalStepFluid`, BDM1/DG0);
- :mod:`femgran.fem.turbulence`: k–ε of the ambient fluid;
- :mod:`femgran.fem.species`, :mod:`femgran.fem.interspecies`: N solid species (dry or with
  buoyancy) and the Coulomb part of the solid–solid force;
- :mod:`femgran.fem.species_fluid`: N solid species in a moving fluid;
- :mod:`femgran.fem.mesh`: the channel mesh with shared-facet ghosts, deposit-profile bins;
- :mod:`femgran.fem.output`: the ParaView writer (VTX and VTK series, the state).

Import :mod:`femgran` before this package (it orders MPI ahead of DOLFINx).
"""

from femgran.fem.solver import FEMSolver, check_supported

__all__ = ["FEMSolver", "check_supported"]
