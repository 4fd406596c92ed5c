r"""Bounded linear variational inequalities on PETSc SNES VI: the packing switch and friction.

Find x with lower <= x <= upper and F(x) = A x + q "complementary" to the bounds: F_i = 0 where
x_i is strictly inside, F_i >= 0 at the lower bound, F_i <= 0 at the upper bound. Two
problems of the scheme have this form:

- the **packing switch** (thesis 2.19 / 2.28 with DESIGN.md §3.1.1): x = p >= 0, F the room
  left in each cell after the step in fractions of c* (:func:`femgran.fem.terms.
  packing_operator`, :func:`femgran.fem.terms.packing_rhs`): a cell either keeps room and has
  no pressure, or is full and its pressure holds it so;
- **Coulomb friction** as bounded link impulses (:mod:`femgran.fem.friction`): x = λ with
  |λ| <= Λ, F the relative velocity of the two velocity dofs of each link after the impulses.

The reduced-space semismooth Newton method ``vinewtonrsls`` finds the active set in a few
iterations. Its own convergence test works on the norm of the reduced residual and can report
a failure (e.g. ``DIVERGED_FNORM_NAN``/−5 on mixed scales, or a line-search failure) when the
problem is already solved, so the verdict is the natural residual,
max_i |A_ii (x_i − clip(x_i − F_i/A_ii, lower_i, upper_i))| in the units of F, checked after
every solve (for x >= 0 it is max_i |min(A_ii x_i, F_i)|).

SNES VI counts an unknown within ``snes_vi_zero_tolerance`` of a bound (with F pushing it there)
as on that bound and never moves it. When a solve ends above the tolerance, such unknowns are put
exactly on their bounds before the next solve from the iterate (:meth:`BoundedVI._snap`), so
that the iterate is the one SNES's active set describes. Without it, friction links whose bound
is below that tolerance (a trace) kept λ = 0 (dry A1.4, a = 6, 1 cm: the run stopped at 0.125 s,
see :meth:`BoundedVI._snap`). Solves that converge are left as they were: put on the bounds
before every solve, the unknowns moved by up to 1.7e-8 m/s (in units of F, below the
tolerance), which the frictional mixture step amplified (split set 1, F = 0.25, corner pressure
against the monodisperse run 1.2e-5 of its peak at 0.3 s, at most 7.2e-7 without;
``tests/fem/test_fem_species.py``).

On the friction problem the reduced systems hold chains of links that are singular up to a
small diagonal shift (:data:`femgran.fem.friction.SHIFT`); with a relative shift of
1e-12 the direct solves are too inexact and the active set cycles (measured: 50+ iterations
at a natural residual of 3e-7 m/s for a layer at rest on a 20° bed, and the same with a
primal–dual active set method on PETSc); with 1e-9 the active set settles in 2–6 iterations
for that layer (1–3, and 8–12 in the first outer iteration of a step, in the thesis-grid
collapse of set 1, with the natural residual at 1e-12–1e-11 m/s), where the reduced residual
stalls above ``snes_atol``: the friction's VI therefore stops on a settled
active set (``natural_stop``, :meth:`BoundedVI._converged`), without which its solves ran to
``snes_max_it``.

SNES VI builds the reduced system A_II of every Newton iteration anew (a submatrix, an ordering,
a symbolic and a numeric factorization), also where the active set and A are those of the last
iteration or solve — which they often are in the outer iterations of a step. With ``cached``
the same reduced-space Newton (``vinewtonrsls`` with the basic line search, SNES's stopping
tests, :meth:`BoundedVI._newton`) runs in Python and keeps its reduced system: the same active
set with new values of A refills it in place (a numeric factorization only), the same set and A
reuse the factorization. The packing and the joint (fluid, packing) pressure VIs use it; the
answers are SNES's to round-off (set 1, a = 3, the thesis grid, k–ε air, 120 steps on 2 ranks:
kinetic energy and corner pressure to 13 digits, the same iteration counts) and the pressure
sub-step took 379 against 682 ms per step; of 912 reduced solves 314 needed a new pattern, 211 a
numeric factorization only and 387 none (``BoundedVI.factorizations``). The friction VI stays on
SNES: its active set changed in 3816 of 3942 of its reduced solves there, so caching gained
nothing (201 against 184 ms per step).

A failed reduced solve (a zero pivot of PETSc's LU, which does not pivot) ends the solve with
``DIVERGED_LINEAR_SOLVE`` for the caller's pivoting fallback, and the SNES is built anew: on
several ranks the failure otherwise stayed with it and failed every later solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

__all__ = ["DEFAULT_OPTIONS", "PARALLEL_CHAINS", "PARALLEL_DIRECT", "PIVOTING", "RESTARTS",
           "BoundedVI", "VIResult"]

#: Further SNES solves from the last iterate while its natural residual is above the tolerance
#: and each one at least halves it.
RESTARTS = 3

DEFAULT_OPTIONS: dict[str, object] = {
    "snes_type": "vinewtonrsls",
    "snes_linesearch_type": "basic",
    "snes_atol": 1.0e-13,
    "snes_rtol": 1.0e-14,
    "snes_stol": 0.0,
    "snes_max_it": 50,
    # an unknown this close to a bound counts as on it (PETSc's default 1e-8 is absolute: too
    # coarse for friction impulses of 1e-5 kg m/s per m)
    "snes_vi_zero_tolerance": 1.0e-16,
    "ksp_type": "preonly",
    "pc_type": "lu",  # PETSc's own (40 % faster on the friction chains than MUMPS)
    "pc_factor_mat_solver_type": "petsc",
}

#: The reduced systems' direct solve on several ranks: every rank gathers the whole system and
#: factors it with PETSc's own LU (PCREDUNDANT). MUMPS, used before, cost per solve on 2 ranks
#: 3× the serial LU for the joint fluid/packing pressure and 20–30× for the friction chains (set 1,
#: a = 3, 1 cm cells, k–ε air, to 0.1 s: pressure 15.5 s, friction 73 s against 4.5 s and —
#: with :data:`PARALLEL_CHAINS` — 3.6 s; serial 5.1 s and 2.4 s; same front, kinetic energy and
#: corner pressure to 10 digits; loaded machine; ``mpiexec -n 2 femgran run set1 --backend fem
#: --set initial.aspect_ratio=3 --set geometry.length=1.5 --set numerics.fem.h=0.01 --set
#: time.t_end=0.1``, ``wall_time_per_phase_s`` of its summary.json).
#: Each rank holds the whole reduced system: on many ranks MUMPS may scale better (not
#: measured); a scene chooses it with ``numerics.fem.petsc_options.<sub-step>.pc_type = "lu"``
#: and ``pc_factor_mat_solver_type = "mumps"``.
PARALLEL_DIRECT: dict[str, object] = {
    "pc_type": "redundant",
    "redundant_pc_type": "lu",
    "redundant_pc_factor_mat_solver_type": "petsc",
}

#: A pivoting direct solve (MUMPS, on any number of ranks): the fallback where PETSc's LU meets
#: a zero pivot.
PIVOTING: dict[str, object] = {"pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}

#: The friction chains' reduced systems on several ranks (SPD: C M⁻¹ Cᵀ plus its shift):
#: conjugate gradients, block Jacobi with PETSc's LU of each rank's block in the dof order. A
#: chain lies mostly within one rank, so CG converges in a few iterations; faster than
#: :data:`PARALLEL_DIRECT` there (3.6 s against 14.5 s on the case above).
PARALLEL_CHAINS: dict[str, object] = {
    "ksp_type": "cg",
    "pc_type": "bjacobi",
    "sub_pc_type": "lu",
    "sub_pc_factor_mat_ordering_type": "natural",
    "ksp_rtol": 1.0e-14,
    "ksp_atol": 1.0e-30,
    "ksp_max_it": 1000,
}


@dataclass
class VIResult:
    """What one solve did."""

    iterations: int
    reason: int  # SNES converged reason (informative only, see the module docs)
    error: float  # natural residual, in the units of F
    converged: bool


class BoundedVI:
    """lower <= x <= upper ⊥ F(x) = A x + q, with A and q set by the caller.

    Args:
        A: the operator; its values may change between solves, its pattern not.
        prefix: PETSc options prefix of the SNES and its KSP.
        options: PETSc options (without the prefix), applied over :data:`DEFAULT_OPTIONS`.
        tol: accepted natural residual (units of F).
        parallel: the linear solve's options on several ranks, over :data:`DEFAULT_OPTIONS`
            and under ``options`` (default :data:`PARALLEL_DIRECT`).
        natural_stop: stop SNES where a Newton step left the active set unchanged and the
            natural residual is below ``tol`` (:meth:`_converged`); otherwise SNES stops on its
            own tests on the reduced residual alone.
        cached: solve with :meth:`_newton`, which keeps its reduced system and factorization
            while the active set (and A) stay (module docs), instead of SNES VI; the options'
            ``snes_atol``, ``snes_rtol``, ``snes_max_it`` and the KSP/PC options apply alike
            (with another ``snes_type`` or line search in the options SNES runs).

    Attributes:
        q: the constant part of F (set its owned values before :meth:`solve`).
    """

    def __init__(self, A: PETSc.Mat, prefix: str, options: dict | None = None,
                 tol: float = 1.0e-10, parallel: dict | None = None, natural_stop: bool = False,
                 cached: bool = False):
        self.A = A
        self.tol = tol
        self.q = A.createVecLeft()
        self.x = A.createVecRight()
        self.f = A.createVecLeft()
        self.lower = A.createVecRight()
        self.upper = A.createVecRight()
        defaults = dict(DEFAULT_OPTIONS)
        if A.getComm().getSize() > 1:
            defaults.update(PARALLEL_DIRECT if parallel is None else parallel)
        merged = {**defaults, **(options or {})}
        #: SNES VI's distance to a bound at which an unknown counts as on it (PETSc's own default
        #: where the options leave it)
        self.zero_tol = float(merged.get("snes_vi_zero_tolerance", 1.0e-8))
        self._setup = (prefix, merged, natural_stop)
        # the cached Newton is vinewtonrsls with the basic line search: other SNES choices of a
        # scene's options run on SNES
        self.cached = cached and (merged.get("snes_type"), merged.get("snes_linesearch_type")) == (
            "vinewtonrsls", "basic")
        #: SNES's tolerances (rtol, atol, max_it), which :meth:`_newton` stops on alike
        self.tolerances = (float(merged["snes_rtol"]), float(merged["snes_atol"]),
                           int(merged["snes_max_it"]))
        self.snes = None if self.cached else self._create_snes()
        self._bounds = None  # (diagonal, lower, upper) of the solve in progress
        self._fnorm0 = 0.0
        self._last_active = None
        # the cached reduced system (``cached``): inactive mask, its IS, A_II, its KSP, A's state
        self._reduced = None
        self.ksp = self._create_ksp() if self.cached else None
        #: factorizations of reduced systems (``cached``): new active sets, new values of A
        self.factorizations = {"pattern": 0, "values": 0, "reused": 0}

    def _create_snes(self) -> PETSc.SNES:
        """The SNES VI on ``A`` with this VI's options, residual and stopping test."""
        prefix, merged, natural_stop = self._setup
        snes = PETSc.SNES().create(self.A.getComm())
        snes.setOptionsPrefix(prefix)
        set_options(prefix, merged, snes.setFromOptions)
        snes.setFunction(self._residual, self.f)
        snes.setJacobian(self._jacobian, self.A, self.A)
        if natural_stop:
            snes.setConvergenceTest(self._converged)
        return snes

    def _create_ksp(self) -> PETSc.KSP:
        """The reduced systems' direct solve of ``cached`` (the options SNES gives its KSP)."""
        prefix, merged, _ = self._setup
        ksp = PETSc.KSP().create(self.A.getComm())
        ksp.setOptionsPrefix(prefix)
        set_options(prefix, {k: v for k, v in merged.items() if not k.startswith("snes_")},
                    ksp.setFromOptions)
        return ksp

    def _newton(self, lower, upper) -> tuple[int, int]:
        """Reduced-space semismooth Newton, SNES ``vinewtonrsls`` with the basic line search.

        Each iteration takes the active set of the iterate (:meth:`_active`), solves the
        reduced system A_II δ = F_I on the inactive unknowns and steps x ← clip(x − δ) onto the
        bounds; it stops on SNES's tests on the 2-norm of the reduced residual F_I (``snes_atol``,
        ``snes_rtol``, ``snes_max_it``). Unlike SNES, which builds a new A_II and factors it
        anew in every iteration, the reduced system is kept (:meth:`_reduced_solve`): while the
        active set stays, a new A costs a numeric factorization only, and an unchanged A none.
        Returns (iterations, SNES converged reason).
        """
        natural_stop = self._setup[2]
        comm = self.A.getComm().tompi4py()
        it = 0
        while True:
            self._residual(None, self.x, self.f)
            active = self._active(lower, upper)
            inactive = active == 0
            f = self.f.getArray(readonly=True)
            fnorm = np.sqrt(comm.allreduce(float(np.sum(f[inactive] ** 2)), op=MPI.SUM))
            reason = self._verdict(it, fnorm, active, natural_stop)
            if reason != PETSc.SNES.ConvergedReason.ITERATING:
                return it, reason
            if not self._reduced_solve(inactive):
                return it, PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
            self.x.setArray(np.clip(self.x.getArray(readonly=True), lower, upper))
            it += 1

    def _reduced_solve(self, inactive: np.ndarray) -> bool:
        """x_I ← x_I − A_II⁻¹ F_I with the cached reduced system; False if the solve failed.

        A new active set builds a new A_II (a symbolic and numeric factorization); the same set
        with new values of A (``A.stateGet()``) refills A_II in place (numeric only: same
        pattern); the same set and A reuse the factorization.
        """
        comm = self.A.getComm().tompi4py()
        red = self._reduced
        same = red is not None and np.array_equal(red["inactive"], inactive)
        same = comm.allreduce(same, op=MPI.LAND)
        state = self.A.stateGet()
        if not same:
            self._drop_reduced()
            start = self.A.getOwnershipRange()[0]
            idx = (np.flatnonzero(inactive) + start).astype(PETSc.IntType)
            iset = PETSc.IS().createGeneral(idx, comm=self.A.getComm())
            sub = self.A.createSubMatrix(iset, iset)
            self.ksp.reset()  # a KSP keeps the sizes of its first operator
            self.ksp.setOperators(sub)
            red = self._reduced = {"inactive": inactive.copy(), "is": iset, "sub": sub,
                                   "state": state, "dx": sub.createVecRight()}
            self.factorizations["pattern"] += 1
        elif state != red["state"]:
            self.A.createSubMatrix(red["is"], red["is"], red["sub"])
            self.ksp.setOperators(red["sub"])
            red["state"] = state
            self.factorizations["values"] += 1
        else:
            self.factorizations["reused"] += 1
        rhs = self.f.getSubVector(red["is"])
        try:
            self.ksp.solve(rhs, red["dx"])
        finally:
            self.f.restoreSubVector(red["is"], rhs)
        if self.ksp.getConvergedReason() < 0:
            # a zero pivot of PETSc's LU: a new KSP for the next solve, and none of this one
            self._drop_reduced()
            self.ksp.destroy()
            self.ksp = self._create_ksp()
            return False
        xs = self.x.getSubVector(red["is"])
        xs.axpy(-1.0, red["dx"])
        self.x.restoreSubVector(red["is"], xs)
        return True

    def _drop_reduced(self) -> None:
        if self._reduced is not None:
            for key in ("is", "sub", "dx"):
                self._reduced[key].destroy()
            self._reduced = None

    def _residual(self, _snes, x, f):
        self.A.mult(x, f)
        f.axpy(1.0, self.q)

    def _jacobian(self, _snes, _x, _J, _P):
        return None  # A is constant during a solve

    def _converged(self, snes, it, norms):
        """SNES's stopping test with ``natural_stop``: a settled active set, then SNES's own.

        A Newton iterate solves the reduced system of the last iterate's active set exactly;
        where its own active set is the same and its natural residual is below the tolerance,
        it is the solution (to the reduced solve's precision). On the friction chains the
        reduced residual stalls there at 1e-12–1e-11 m/s, above ``snes_atol``, so that SNES's
        own test ran friction solves to ``snes_max_it`` (set 1, a = 3, thesis grid, k–ε air,
        steps 40–42: 50 iterations, an LU each, per friction solve, the natural residual at
        1e-11 m/s from iteration 1–9). The natural residual alone is not enough: it passes
        iterates whose active set is still moving (measured on an 8-link trace chain: 6e-8
        m/s after one iteration with λ 8e-7 off the answer, exact after two). SNES's own tests
        (atol, rtol, stol, max_it, a non-finite norm) stay, so that a stall with the natural
        residual above the tolerance ends the SNES solve as before and :meth:`solve` restarts
        it.
        """
        xnorm, snorm, fnorm = norms
        self._residual(None, self.x, self.f)
        stol = snes.getTolerances()[2]
        return self._verdict(it, fnorm, self._active(*self._bounds[1:]), True,
                             it > 0 and snorm < stol * xnorm)

    def _verdict(self, it: int, fnorm: float, active: np.ndarray, natural_stop: bool,
                 small_step: bool = False) -> int:
        """The stopping tests of :meth:`_converged` (SNES) and :meth:`_newton` (``cached``).

        With ``natural_stop`` first a settled active set with the natural residual below
        ``tol``; then SNES's own tests on the reduced residual's norm ``fnorm``: a non-finite
        norm, ``snes_atol``, ``snes_rtol`` relative to iteration 0, a small step (SNES's
        ``snes_stol``, given as ``small_step``), ``snes_max_it``. Needs ``self.f`` = F(x).
        """
        reasons = PETSc.SNES.ConvergedReason
        if it == 0:
            self._fnorm0 = fnorm
        if natural_stop:
            settled = it > 0 and np.array_equal(active, self._last_active)
            settled = self.A.getComm().tompi4py().allreduce(settled, op=MPI.LAND)
            self._last_active = active
            # the natural residual only for a settled active set (``settled`` is the same on
            # all ranks, so the collective call is too)
            if settled and self._natural_residual(*self._bounds) <= self.tol:
                return reasons.CONVERGED_FNORM_ABS  # informative only (see the module docs)
        if not np.isfinite(fnorm):
            return reasons.DIVERGED_FUNCTION_NANORINF
        rtol, atol, max_it = self.tolerances
        if fnorm < atol:
            return reasons.CONVERGED_FNORM_ABS
        if it > 0 and fnorm <= rtol * self._fnorm0:
            return reasons.CONVERGED_FNORM_RELATIVE
        if small_step:
            return reasons.CONVERGED_SNORM_RELATIVE
        if it >= max_it:
            return reasons.DIVERGED_MAX_IT
        return reasons.ITERATING

    def _active(self, lower, upper) -> np.ndarray:
        """Where ``x`` is on a bound with F pushing it there (SNES VI's active set), −1/0/+1.

        Reads ``self.f`` = F(x), which must be current.
        """
        xs = self.x.getArray(readonly=True)
        f = self.f.getArray(readonly=True)
        at_upper = (xs >= upper - self.zero_tol) & (f < 0.0)
        at_lower = (xs <= lower + self.zero_tol) & (f > 0.0)
        return at_upper.astype(np.int8) - at_lower.astype(np.int8)

    def solve(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> VIResult:
        """Solve for the owned values ``x`` (updated in place), starting from them.

        Args:
            x: owned unknowns, the initial guess (clipped to the bounds).
            lower: owned lower bounds (``-PETSc.INFINITY`` for none).
            upper: owned upper bounds (``PETSc.INFINITY`` for none); equal bounds fix a value.
        """
        self.lower.setArray(lower)
        self.upper.setArray(upper)
        if self.snes is not None:
            self.snes.setVariableBounds(self.lower, self.upper)
        self.x.setArray(np.clip(x, lower, upper))
        d = self.A.getDiagonal().getArray(readonly=True)
        self._bounds = (d, lower, upper)
        its, best = 0, np.inf
        for attempt in range(1 + RESTARTS):
            if attempt:
                self._snap(lower, upper)
            if self.cached:
                it, reason = self._newton(lower, upper)
                its += it
            else:
                self.snes.solve(None, self.x)
                reason = self.snes.getConvergedReason()
                its += self.snes.getIterationNumber()
            error = self._natural_residual(d, lower, upper)
            if reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE:
                if self.cached:  # _reduced_solve made a new KSP
                    break
                # on several ranks (PCREDUNDANT) a failed factorization (a zero pivot) fails
                # every later solve of the same SNES, regular systems too (measured: set 1,
                # a = 3, thesis grid, 2 ranks: from t = 0.89 s on every joint pressure solve fell
                # back to MUMPS, 150 against 37 ms a solve; resumed from its checkpoint at 1.2 s,
                # the same run needed no fallback): the next solve gets a new SNES, this one is
                # left to the caller's fallback
                self.snes.destroy()
                self.snes = self._create_snes()
                break
            # SNES stops on its reduced residual (e.g. reason 3, relative decrease) while the
            # natural residual can still sit just above tol: go on from the iterate (with the
            # unknowns SNES holds as active put on their bounds), as long as that improves it
            if error <= self.tol or not error < 0.5 * best:
                break
            best = error
        x[:] = self.x.getArray(readonly=True)
        return VIResult(its, reason, error, error <= self.tol)

    def _snap(self, lower, upper) -> None:
        """Put the unknowns that SNES VI counts as on a bound exactly on it.

        ``vinewtonrsls`` takes x_i as active at its upper bound where x_i >= upper_i − zero_tol
        and F_i < 0 (at its lower bound alike) and never moves an active unknown: one that is
        only near its bound stays where it is. Where the two bounds are closer than zero_tol
        (friction links of a trace, |λ| <= 6e-17 N s/m against 1e-16) an initial λ = 0 was
        kept while F pushed it to the bound: SNES reported convergence of the reduced residual
        with a natural residual of A_ii·6e-17 = 1.2e-7 m/s left (dry A1.4, a = 6, 1 cm, step 50,
        the interaction impulses of the two species).
        """
        self._residual(None, self.x, self.f)
        active = self._active(lower, upper)
        xs = self.x.getArray(readonly=True)
        self.x.setArray(np.where(active > 0, upper, np.where(active < 0, lower, xs)))

    def _natural_residual(self, d, lower, upper) -> float:
        """The natural residual, max |d (x − clip(x − F/d, lo, hi))| over all ranks."""
        xs = self.x.getArray(readonly=True)
        self._residual(None, self.x, self.f)
        f = self.f.getArray(readonly=True)
        # d·(±PETSc.INFINITY) overflows to ±inf (harmless in the clip), and is nan where d = 0
        # (discarded below)
        with np.errstate(invalid="ignore", over="ignore"):
            # d (x − clip(x − F/d, lo, hi)), multiplied through by d > 0
            nat = d * xs - np.clip(d * xs - f, d * lower, d * upper)
        nat = np.where(d > 0, nat, np.where(lower < upper, f, 0.0))
        local = float(np.max(np.abs(nat), initial=0.0))
        return self.A.getComm().tompi4py().allreduce(local, op=MPI.MAX)

    def destroy(self) -> None:
        """Free the PETSc objects."""
        self._drop_reduced()
        for obj in (self.snes, self.ksp, self.q, self.x, self.f, self.lower, self.upper):
            if obj is not None:
                obj.destroy()


def set_options(prefix: str, options: dict, apply) -> None:
    """Put ``options`` under ``prefix`` in PETSc's database, ``apply()`` them, remove them."""
    db = PETSc.Options()
    for key, value in options.items():
        db[f"{prefix}{key}"] = value
    try:
        apply()
    finally:
        for key in options:
            db.delValue(f"{prefix}{key}")
