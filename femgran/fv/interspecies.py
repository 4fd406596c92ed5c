"""Coulomb friction of several solid species as one QP: own shear (2.49) and interaction (2.38).

Each species α has the Mohr–Coulomb shear of its own stress, s_αij ∂pα/∂xj tan φα (2.49),
bounded link impulses λα between neighbouring velocity dofs (the monodisperse projection of
:mod:`femgran.fv.solver`). The solid–solid interaction force of eq. 2.38 has a Coulomb part too,

    −Σ_{β≠α} s_βαij tan φβα (cα ∂pβ/∂xj + cβ ∂pα/∂xj),   s_βαij = sgn ∂(uβi − uαi)/∂xj, i ≠ j,

which acts on the *relative* shear rate of two species, equal and opposite on them
(s_βαij = −s_αβij, eq. 2.38). Its sign is as set-valued as the own shear's (undefined where two
species shear alike), so it is written the same way: a bounded impulse μαβ on every inner link,
acting on the relative link velocity C (uβ − uα) — +Cᵀμ on β, −Cᵀμ on α — with the bound

    |μαβ| <= Δt tan φαβ (c̄α p̄β + c̄β p̄α) A        (the link means c̄, p̄ of its cells),

the shear-stress bound of eq. 2.34, |τ̂βα| <= pβ tan φβα, weighted by the volume fractions of
2.33–2.36 as the normal parts are. Both kinds of impulse are the unknowns of one box-constrained
QP, min ½ xᵀ G M⁻¹ Gᵀ x + xᵀ G u*, |x| <= bound, with G stacking the own links of every species
and the relative links of every pair (solved by Gauss–Seidel over the two kinds, as it is
singular in x), and M⁻¹ the per-face inverse masses (drag-coupled to the
fluid and to each other in a moving fluid, :mod:`femgran.fv.species_fluid`). The interaction
is the thesis's (eq. 2.49 has it always; no switch): where two species are packed and shear
differently it brakes their relative shear; where they move alike — identical species split
from one (thesis §5.2.1), or any mixture in rigid motion — C (uβ − uα) = 0 and μ = 0 solves the
QP, so it changes nothing. Wall links carry no interaction (the wall is not a species).

The thesis takes φ12 = φ1 = φ2 for all its mixtures (§5.2); for unequal angles tan φαβ is here
the mean of the two species' tan φ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from femgran.fv.grid import chain_shift
from femgran.fv.lcp import solve_box_qp

__all__ = ["pair_tangents", "pair_bounds", "joint_friction", "JointResult", "MAX_SWEEPS",
           "SWEEP_TOL"]

#: Gauss–Seidel sweeps between the own and the interaction impulses within one friction solve.
MAX_SWEEPS = 20
#: Largest velocity change of a Gauss–Seidel sweep at which the sweeps stop (m/s).
SWEEP_TOL = 1.0e-4


def pair_tangents(tan_phis) -> list[tuple[int, int, float]]:
    """The species pairs (α < β) with tan φαβ > 0: the mean of the species' tan φ (-)."""
    out = []
    for a in range(len(tan_phis)):
        for b in range(a + 1, len(tan_phis)):
            t = 0.5 * (tan_phis[a] + tan_phis[b])
            if t > 0:
                out.append((a, b, t))
    return out


def pair_bounds(links, cs, ps, pairs, dt) -> list[tuple[int, int, np.ndarray]]:
    """Bounds Δt tan φαβ (c̄α p̄β + c̄β p̄α) A of the interaction impulses on every link (N s/m).

    Args:
        links: the friction links of one velocity component (:class:`~femgran.fv.grid.Links`).
        cs: volume fractions of the species (N, nx, ny) (-).
        ps: packing pressures of the species (N, nx, ny) (Pa).
        pairs: from :func:`pair_tangents`.
        dt: time step (s).

    Returns:
        (α, β, bound per link), zero on the wall links.
    """
    inner = links.b >= 0
    cbar = [links.mean @ c.ravel() for c in cs]
    pbar = [links.mean @ np.maximum(p, 0.0).ravel() for p in ps]
    return [(a, b, np.where(inner, dt * t * (cbar[a] * pbar[b] + cbar[b] * pbar[a])
                            * links.area, 0.0)) for a, b, t in pairs]


@dataclass
class JointResult:
    """Outcome of :func:`joint_friction`: impulses (own, per pair), iterations, convergence."""

    x: tuple
    iterations: int
    converged: bool
    kkt_error: float
    sweeps: int


def joint_friction(links, minv, solid, vel, own_bounds, pairs, x0=None, cache=None,
                   grad_tol=1e-7, sweep_tol=SWEEP_TOL, max_sweeps=MAX_SWEEPS,
                   max_iterations=50):
    """Solve the friction QP of all species of one velocity component.

    The own impulses of all species are one QP (coupled through M⁻¹ in a fluid); every pair's
    interaction impulses another, on the pair's relative link velocities (tridiagonal). An
    interaction impulse moves the velocities exactly as a pair of opposite own impulses does,
    so the joint QP in both is singular in the impulses (not in the velocities); it is solved
    by block Gauss–Seidel over these sub-problems, each exact, until a sweep changes no
    velocity by more than ``sweep_tol`` (the outer SIMPLE iteration, warm-started with the
    impulses, continues from there).

    Args:
        links: the friction links of the component (:class:`~femgran.fv.grid.Links`; C is
            its link–dof incidence, n_links × n_dofs).
        minv: per-dof inverse mass matrix among the constituents, (n_dofs, K, K) (m/kg);
            the solid species are the columns ``solid``.
        solid: the index in minv of every solid species (N entries).
        vel: the species' velocities before friction (N arrays of n_dofs) (m/s).
        own_bounds: bound of every species' own link impulses (N arrays of n_links; inf for a
            no-slip wall) (N s/m).
        pairs: (α, β, bound per link) of the interaction impulses, :func:`pair_bounds`.
        x0: ``JointResult.x`` of the last solve (warm start) or None.
        cache: factorisation cache of :func:`~femgran.fv.lcp.solve_box_qp` (own QP).
        grad_tol: tolerance of every sub-QP on the link velocities (m/s).
        sweep_tol: largest velocity change of a Gauss–Seidel sweep at which it stops (m/s).
        max_sweeps: limit of the sweeps.
        max_iterations: active-set iterations allowed to every sub-QP
            (:func:`femgran.fv.solver.friction_iterations` of the grid).

    Returns:
        (velocity change of every constituent, K arrays of n_dofs; a :class:`JointResult`).
    """
    C, CT = links.C, links.CT
    n = len(solid)
    m, nd = C.shape
    K = minv.shape[1]
    vel = [v.ravel() for v in vel]
    pairs = [pr for pr in pairs if np.any(pr[2] > 0)]  # a pair without contact does nothing
    # dry (no drag coupling): the own QP is one tridiagonal problem per species' chains
    coupled = any(np.any(minv[:, sa, sb] != 0) for sa in solid for sb in solid if sa != sb)
    bound = np.concatenate(list(own_bounds))

    if coupled:
        Ms = sp.bmat([[sp.diags(minv[:, sa, sb]) for sb in solid] for sa in solid],
                     format="csr")
        Go = sp.block_diag([C] * n, format="csr")
        A = (Go @ Ms @ Go.T).tocsr()
        A = (A + sp.diags(chain_shift(A.diagonal()))).tocsr()  # as Links.chain_operator
    else:
        own_ops = [links.chain_operator(minv[:, sa, sa]) for sa in solid]

    def own_qp(rhs, x_start):
        if coupled:
            return solve_box_qp(A, rhs, -bound, bound, x0=x_start, grad_tol=grad_tol,
                                cache=cache, max_iterations=max_iterations)
        x = np.empty(n * m)
        its, ok, e = 0, True, 0.0
        for a in range(n):
            sl = slice(a * m, (a + 1) * m)
            r = solve_box_qp(own_ops[a], rhs[sl], -bound[sl], bound[sl],
                             x0=None if x_start is None else x_start[sl], grad_tol=grad_tol,
                             max_iterations=max_iterations)
            x[sl] = r.x
            its, ok, e = its + r.iterations, ok and r.converged, max(e, r.kkt_error)
        return JointResult(x, its, ok, e, 0)

    lam = None if x0 is None or x0[0] is None or x0[0].size != n * m else x0[0]
    mus = [np.zeros(m) for _ in pairs]
    if x0 is not None and len(x0[1]) == len(pairs):
        mus = [mu.copy() for mu in x0[1]]
    pair_ops = []
    for a, b, _ in pairs:
        w = (minv[:, solid[a], solid[a]] + minv[:, solid[b], solid[b]]
             - minv[:, solid[a], solid[b]] - minv[:, solid[b], solid[a]])
        pair_ops.append(links.chain_operator(w))

    def pair_impulses():
        imp = [np.zeros(nd) for _ in range(n)]
        for (a, b, _), mu in zip(pairs, mus):
            t = CT @ mu
            imp[a] = imp[a] - t
            imp[b] = imp[b] + t
        return imp

    def velocities(imp):
        return [vel[a] + sum(minv[:, solid[a], solid[b]] * imp[b] for b in range(n))
                for a in range(n)]

    iterations, converged, err, sweeps = 0, True, 0.0, 0
    own_imp = [np.zeros(nd) for _ in range(n)]
    for sweeps in range(1, max_sweeps + 1):
        before = velocities([o + q for o, q in zip(own_imp, pair_impulses())])
        base = velocities(pair_impulses())
        res = own_qp(np.concatenate([C @ v for v in base]), lam)
        iterations += res.iterations
        converged &= res.converged
        err = max(err, res.kkt_error)
        lam = res.x
        own_imp = [CT @ lam[a * m:(a + 1) * m] for a in range(n)]
        for p_i, ((a, b, bd), op) in enumerate(zip(pairs, pair_ops)):
            mus[p_i] = np.zeros(m)
            cur = velocities([o + q for o, q in zip(own_imp, pair_impulses())])
            r = solve_box_qp(op, C @ (cur[b] - cur[a]), -bd, bd, x0=None, grad_tol=grad_tol,
                             max_iterations=max_iterations)
            iterations += r.iterations
            converged &= r.converged
            err = max(err, r.kkt_error)
            mus[p_i] = r.x
        after = velocities([o + q for o, q in zip(own_imp, pair_impulses())])
        if not pairs or max(float(np.abs(x - y).max(initial=0.0))
                            for x, y in zip(after, before)) < sweep_tol:
            break
    imp = [o + q for o, q in zip(own_imp, pair_impulses())]
    changes = [sum(minv[:, k, solid[b]] * imp[b] for b in range(n)) for k in range(K)]
    return changes, JointResult((lam, mus), iterations, bool(converged), err, sweeps)
