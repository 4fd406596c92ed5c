r"""The Coulomb part of the solid–solid force (2.38) on RTCF1: the FV's joint friction.

As in the FV reference (:mod:`femgran.fv.interspecies`, whose docstring derives it), the
Coulomb part of eq. 2.38, −Σ_{β≠α} s_βαij tan φβα (cα ∂pβ/∂xj + cβ ∂pα/∂xj), is a bounded
impulse μαβ on every inner link (a mesh vertex off the walls, :mod:`femgran.fem.friction`)
acting on the relative link velocity C (Uβ − Uα) of two species, equal and opposite on them —
+Mβ⁻¹ Cᵀμ on β, −Mα⁻¹ Cᵀμ on α — with the bound

    |μαβ| <= Δt tan φαβ (c̄α p̄β + c̄β p̄α) A,

c̄ and p̄ the means over the four cells at the vertex of the step's old fractions and of the
current packing pressures (clipped at 0), A the link's interface length and tan φαβ the mean
of the two species' tan φ (:func:`femgran.fv.interspecies.pair_tangents`). Wall links carry
no interaction. Every pair's impulses solve a bounded linear VI of the same kind as a species'
own shear, C (Mα⁻¹ + Mβ⁻¹) Cᵀ μ + C (Uβ − Uα) complementary to |μ| <= bound (one
:class:`~femgran.fem.friction.LinkFriction` per pair, wall coefficient 0).

The own shear of all species and the interaction are solved as the FV does
(:func:`femgran.fv.interspecies.joint_friction`), by block Gauss–Seidel sweeps: every species'
own projection on its velocity plus the pair impulses of the last sweep, then every pair's VI
on the current relative velocity with that pair's own impulse taken out. The FV solves the
horizontal and the vertical velocity as two separate QPs, each stopping at the first sweep
that changes none of its velocities by more than :data:`SWEEP_TOL` (at most
:data:`MAX_SWEEPS`); here both components are solved together (their links do not couple)
and a component that has stopped keeps its impulses while the other sweeps on. The pair
impulses are carried from one SIMPLE iteration and step to the next (the first sweep's own
projections see them), as the FV's; a pair without contact anywhere (all bounds 0) is left
out and its impulses dropped. Where two species move alike (species split from one)
C (Uβ − Uα) = 0 and μ = 0: the split invariance is kept.

Everything works on PETSc objects and owned values; the sweep decisions are collective
(``allreduce``), so every rank takes the same number of sweeps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from mpi4py import MPI

from femgran.fem.friction import LinkFriction
from femgran.fem.lcp import VIResult
from femgran.fv.interspecies import MAX_SWEEPS, SWEEP_TOL

__all__ = ["JointFriction", "MAX_OWN_SWEEPS", "OWN_TOL"]

#: Gauss–Seidel sweeps over the species' own projections when a moving fluid couples them
#: (:meth:`JointFriction.set_masses` with ``cross``), and the velocity change of a sweep at
#: which they stop (m/s): the FV solves the coupled own QP directly.
MAX_OWN_SWEEPS = 200
OWN_TOL = 1.0e-10


class JointFriction:
    """Own Coulomb shear of every species and the interaction impulses of every pair.

    Args:
        own: per species its own-shear projection (None: the species has none).
        pairs: (α, β, tan φαβ) of every pair with tan φαβ > 0
            (:func:`femgran.fv.interspecies.pair_tangents`).
        make_links: builds the links of a pair for its tan φαβ (a :class:`LinkFriction` with
            wall coefficient 0).
        length: the owned RT facets' lengths (m).
        horizontal: the owned RT dofs of the horizontal velocity (vertical facets).
        comm: the mesh's communicator.
    """

    def __init__(self, own: Sequence[LinkFriction | None], pairs, make_links: Callable,
                 length: np.ndarray, horizontal: np.ndarray, comm: MPI.Comm):
        self.own = list(own)
        self.pairs = list(pairs)
        self.links = [make_links(t) for _, _, t in self.pairs]
        self.length = length
        self.comm = comm
        first = next(lf for lf in self.links + self.own if lf is not None)
        n_links = first.length.size
        component = np.arange(n_links) % 2  # the Q1 vector's blocks: (x link, y link)
        self._link_dofs = (component == 0, component == 1)
        self._dofs = (horizontal, ~horizontal)
        self._u = first.C.createVecRight()
        self._minv: list[np.ndarray] = []
        self._cross = None  # inverse masses among the species (a moving fluid), or None

    def set_masses(self, minv: Sequence[np.ndarray], cross=None) -> None:
        """This step's inverse facet masses of every species (owned, dof units, 0 on walls).

        ``cross``: in a moving fluid (:mod:`femgran.fem.species_fluid`) the per-facet inverse
        mass matrix among the species, (n_dofs, N, N) (its diagonal is ``minv``): an impulse
        on species β moves species α by ``cross[:, α, β]`` times it (through the drag). The own
        projections are then swept as Gauss–Seidel over the species too, each seeing the
        others' current impulses, until no sweep changes a velocity by :data:`SWEEP_TOL`; the
        FV solves the same coupled own QP in one piece.
        """
        self._minv = list(minv)
        self._cross = cross
        for (a, b, _), lf in zip(self.pairs, self.links):
            w = self._minv[a] + self._minv[b]
            if cross is not None:
                w = w - cross[:, a, b] - cross[:, b, a]
            lf.set_masses(w)

    def pair_loads(self, cs: Sequence[np.ndarray], ps: Sequence[np.ndarray]) -> list:
        """c̄α p̄β + c̄β p̄α of every pair on the owned links, from the owned cells (Pa)."""
        if not self.pairs:
            return []
        ref = self.links[0]
        cbar = [ref.vertex_mean(c) for c in cs]
        pbar = [ref.vertex_mean(np.maximum(p, 0.0)) for p in ps]
        return [cbar[a] * pbar[b] + cbar[b] * pbar[a] for a, b, _ in self.pairs]

    def solve(self, vel, own_loads, pair_loads, dt: float, lams, mus,
              check: Callable[[VIResult, str], None]):
        """The friction impulses of all species for one SIMPLE iteration.

        Args:
            vel: owned velocities (RT fluxes) of the species before friction, pressure
                responses included.
            own_loads: per species the friction pressure of its links (None without own
                shear) (Pa).
            pair_loads: per pair c̄α p̄β + c̄β p̄α on the links (:meth:`pair_loads`) (Pa).
            dt: time step (s).
            lams: per species its own impulses of the last solve (warm start) or None.
            mus: per pair its impulses of the last solve, None where it was left out.
            check: called with every VI's result and what it solved, the species index or
                "α/β" for a pair (raises on failure).

        Returns:
            (velocity change of every species (owned), own impulses, pair impulses, VI
            iterations, sweeps).
        """
        lams = list(lams)
        bounds = [np.where(lf.active, dt * lf.tan * p * lf.length, 0.0)
                  for lf, p in zip(self.links, pair_loads)]
        live = [self.comm.allreduce(bool(np.any(b > 0)), op=MPI.LOR) for b in bounds]
        mus = [(np.zeros(b.size) if m is None else m.copy()) if ok else None
               for m, b, ok in zip(mus, bounds, live)]
        active = [k for k, ok in enumerate(live) if ok]
        pushes = {k: self.links[k].transpose(mus[k]) for k in active}  # Cᵀμ
        own_imp = [np.zeros_like(v) for v in vel]  # Cᵀλ of every species
        self.own_sweeps = 0  # the most Gauss–Seidel sweeps of the own projections (coupled)
        done = [False, False]  # per velocity component: its sweeps have stopped
        coupled = self._cross is not None and sum(fr is not None for fr in self.own) > 1
        iterations, sweeps = 0, 0
        for sweeps in range(1, MAX_SWEEPS + 1):
            before = self._velocities(vel, own_imp, pushes)
            # the own shear of all species for the current pair impulses: one projection each
            # (dry), or Gauss–Seidel over the species to OWN_TOL (coupled through the fluid:
            # the FV's coupled own QP, solved exactly)
            for inner in range(1, (MAX_OWN_SWEEPS if coupled else 1) + 1):
                self.own_sweeps = max(self.own_sweeps, inner)
                start = self._velocities(vel, own_imp, pushes)
                for a, fr in enumerate(self.own):
                    if fr is None:
                        continue
                    # without its own impulses; with the others' current ones (moving fluid)
                    others = [o if (b != a and coupled) else np.zeros_like(o)
                              for b, o in enumerate(own_imp)]
                    self._u.setArray(self._velocities(vel, others, pushes)[a])
                    x, res = fr.project(self._u, own_loads[a], dt, lams[a])
                    check(res, str(a))
                    iterations += res.iterations
                    lams[a] = self._keep(lams[a], x, done)
                    own_imp[a] = fr.transpose(lams[a])
                if coupled:
                    moved = self._velocities(vel, own_imp, pushes)
                    local = max((float(np.max(np.abs(u - w) / self.length, initial=0.0))
                                 for u, w in zip(moved, start)), default=0.0)
                    if self.comm.allreduce(local, op=MPI.MAX) < OWN_TOL:
                        break
            for k in active:
                a, b, _ = self.pairs[k]
                lf = self.links[k]
                pushes[k] = np.zeros_like(pushes[k])
                cur = self._velocities(vel, own_imp, pushes)
                self._u.setArray(cur[b] - cur[a])
                x, res = lf.project(self._u, pair_loads[k], dt, mus[k])
                check(res, f"{a}/{b}")
                iterations += res.iterations
                mus[k] = self._keep(mus[k], x, done)
                pushes[k] = lf.transpose(mus[k])
            after = self._velocities(vel, own_imp, pushes)
            for c in (0, 1):
                if not done[c]:
                    dofs = self._dofs[c]
                    local = max((float(np.max(np.abs(u - w)[dofs] / self.length[dofs],
                                               initial=0.0)) for u, w in zip(after, before)),
                                default=0.0)
                    done[c] = self.comm.allreduce(local, op=MPI.MAX) < SWEEP_TOL
            if not active or all(done):  # the own projections alone: exact after one
                break
        self.impulses = self._impulses(own_imp, pushes)
        after = self._velocities(vel, own_imp, pushes)
        return [u - v for u, v in zip(after, vel)], lams, mus, iterations, sweeps

    def _impulses(self, own_imp, pushes):
        """The net impulse Cᵀ(λ + Σ μ) on every species (dof units)."""
        out = [o.copy() for o in own_imp]
        for k, push in pushes.items():
            a, b, _ = self.pairs[k]
            out[a] -= push
            out[b] += push
        return out

    def _velocities(self, vel, own_imp, pushes):
        """Velocities with the own impulses Cᵀλ and the pairs' Cᵀμ."""
        imp = self._impulses(own_imp, pushes)
        if self._cross is None:
            return [v + m * i for v, m, i in zip(vel, self._minv, imp)]
        n = len(vel)
        return [vel[a] + sum(self._cross[:, a, b] * imp[b] for b in range(n))
                for a in range(n)]

    def _keep(self, old, new, done):
        """``new``, with the impulses of the stopped components kept at ``old``."""
        if old is None:
            return new
        out = new.copy()
        for c in (0, 1):
            if done[c]:
                out[self._link_dofs[c]] = old[self._link_dofs[c]]
        return out
