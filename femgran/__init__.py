"""femgran: continuum mixture theory of dense heterogeneous granular flows.

FEniCSx finite elements (:mod:`femgran.fem`) checked against a finite-volume version of the
thesis's own scheme (:mod:`femgran.fv`). A run is a function of a validated :class:`Scene`.
"""

from __future__ import annotations

# The DOLFINx binary wheel orders MPI ahead of its compiled bindings; it must be imported before
# any dolfinx/petsc4py import. With a DOLFINx from conda, Docker or a distribution there is no
# such package, and nothing needs ordering.
try:  # pragma: no cover - depends on how DOLFINx was installed
    import dolfinx_solver  # noqa: F401
except ImportError:  # pragma: no cover
    pass

__version__ = "0.1.0"
