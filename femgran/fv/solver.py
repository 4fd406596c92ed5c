"""The finite-volume reference: the thesis's staggered-grid scheme (Appendix, §3.2).

One solid species, dry (optionally with the collisional stress of the two-phase model), with
the buoyancy of a fluid at rest, or in a moving fluid (``physics.fluid = "laminar"`` or
``"k-epsilon"``: the two-phase model 2.25–2.27 with 2.14–2.16, the fluid's sub-steps in
:mod:`femgran.fv.fluid` and :mod:`femgran.fv.turbulence`). Several solid species (dry, in a
fluid at rest or in a moving fluid) are solved by :mod:`femgran.fv.species` and
:mod:`femgran.fv.species_fluid`.

One time step, as the thesis's steps (i)–(xi) with its set-valued parts solved as what they are:

(i)   start from the previous step's fields;
(iii) momentum predictor of the solids (implicit; Patankar hybrid convection–diffusion,
      a_P = Σ a_nb + ρ°ΔV/Δt; gravity; the pressure of the last iterate; Patankar implicit
      under-relaxation);
      Mohr–Coulomb shear (thesis 2.20: |τ_ij| <= (1 − δ_ij) p tan φ, on the off-diagonal
      components only) as bounded impulses between neighbouring velocity dofs and to the walls,
      solved exactly as a box-constrained QP: it holds a static zone exactly and never reverses
      a relative motion within a step (``numerics.fv.friction = "projection"``); or the thesis's
      regularised sign s = x/√(x² + δ²) as an implicit diffusion coefficient
      (``"regularised"``, δ = ``numerics.fv.sign_width``);
(vi)  pressure correction of the solids where they are packed — the packing switch (2.19) as
      the complementarity problem p >= 0 ⊥ (c* − c)/(c* Δt) ΔV + Σ_f A ω_f u_f >= 0 with donor
      weights ω_f = c_upwind/c*, which matches the donor-cell transport of step (viii) so that
      it cannot overfill a cell;
(viii) donor-cell transport of the volume fraction with the corrected fluxes (conservative to
      round-off);
(xi)  steps (iii)–(vi) are repeated until the velocity changes by less than
      ``numerics.fv.tol_velocity`` (1 mm/s) between iterations.

The friction pressure is the packing pressure, or (``friction_pressure = "overburden"``, the
default) the larger of it and the weight of the grains above, so that grains left unpacked by
numerical diffusion on the bed still feel Coulomb friction — without it a dilute front sheet has
p = 0, no friction, and slides to the far wall (measured by the FV prototype of issue 3).

Solvers never print or open files: :meth:`FVSolver.step` returns a :class:`StepInfo`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femgran.checkpoint import Stateful
from femgran.fv.grid import Grid, Links
from femgran.fv.lcp import solve_box_qp
from femgran.initial import effective_species, initial_fractions
from femgran.model import mixture_errors
from femgran.scene import Scene, SceneError

__all__ = ["FVSolver", "StepInfo", "SolverDiverged", "check_supported", "COURANT_TRACE",
           "COLLISIONAL_LIMIT"]

#: Faces whose two cells hold on average less than this fraction of c* carry no material; their
#: velocity is reset to zero so that massless velocities cannot grow without bound.
EMPTY = 1.0e-4
#: A cell counts as packed (donor weight 1 into it) above this fraction of c*.
PACKED = 0.99
#: Density floor (fraction of γ c*) of face masses, so that empty faces fall freely.
MASS_FLOOR = 1.0e-6
#: Largest allowed overshoot of c above c* (relative) and undershoot below 0 before a run stops.
BOUNDS_TOL = 2.0e-2
#: The Courant limit is not applied to cells holding less than this fraction of c*: their
#: overdraft c (Co − 1) stays some 1e-12 c*, far inside the bounds, and they would halve every
#: step (FEM, thesis grid, set 1 with k–ε air: from 0.95 s on, for a wall cell above the
#: deposit holding c = 1.1e-60 at a Courant number growing by 2 per second).
COURANT_TRACE = 1.0e-12
#: Largest step number Θ of the explicit collisional pressure
#: (:func:`femgran.closures.kinetic.collisional_number`) a step may start with; above it the
#: step is split like a Courant halving (measured: Θ >= 1.4 grows, Θ <= 0.7 decays).
COLLISIONAL_LIMIT = 1.0
#: Complementarity tolerances: the largest relative velocity of a stuck link, as a fraction of
#: ``numerics.fv.tol_velocity`` (1e-7 m/s for the thesis's 1 mm/s: chains held by two walls
#: carry an indeterminate uniform impulse, regularised at 1e-10, which limits the attainable
#: accuracy to about 1e-8 m/s), and the relative change of a packed cell's volume per step.
FRICTION_TOL = 1.0e-4
PACKING_TOL = 1.0e-10
#: Active-set iterations allowed to a friction projection (every FV friction QP: one species,
#: and each sub-QP of :func:`femgran.fv.interspecies.joint_friction`): this many, or one per
#: link of the longest chain when that is more. The primal–dual active-set method settles in
#: finitely many iterations on these tridiagonal M-matrices, but more of them on longer chains: at
#: 0.25 cm (dry a = 2 column, donor rule, the 161-link vertical chains) a step of t = 0.065 s
#: needed 59, and 50 stopped the run (KKT error 2e-6, even at Δt/64).
FRICTION_ITERATIONS = 50
#: Allowed rise of the mechanical energy (kinetic + potential) above the lowest it has been in
#: the run, as a fraction of M g h0 (:func:`check_energy`).
ENERGY_TOL = 2.0e-2
#: Fluid models with fluid unknowns (a fluid velocity and pressure).
MOVING_FLUIDS = ("laminar", "k-epsilon")


class _CourantExceeded(Exception):
    def __init__(self, courant: float, cell, field_name: str = "c"):
        self.courant, self.cell, self.field = courant, cell, field_name


def _outflow_courant(grid, u, v, dt):
    """Δt/ΔV Σ_out A |u_f| per cell: the fraction of a cell's content its outflow takes."""
    out = np.zeros((grid.nx, grid.ny))
    out[:-1, :] += np.maximum(u, 0) * grid.dy
    out[1:, :] += np.maximum(-u, 0) * grid.dy
    out[:, :-1] += np.maximum(v, 0) * grid.dx
    out[:, 1:] += np.maximum(-v, 0) * grid.dx
    return dt / grid.cell_volume * out


def check_energy(s, scale: float, cell_mass: float) -> None:
    """Stop on energy growth: the mechanical energy may not rise above its lowest so far.

    In the closed box gravity is the only source of work and the potential energy counts it;
    the packing pressure does none (p > 0 only where the volume is held), and friction, the
    collisional viscosity, the drag and the fluid's viscous stress only dissipate (the
    collisional pressure, with T = (d γ̇)², works where grains dilate: within the tolerance on
    the runs measured, see :data:`COLLISIONAL_LIMIT`). So E = KE + PE of solver ``s`` should
    not rise: a rise above the lowest E of the run (``s._energy_low``, from
    the initial ``s._pe0`` = KE0 + PE0) by more than ENERGY_TOL × ``scale`` (M g h0) plus the
    kinetic energy of one full cell (``cell_mass``) at the largest speed is a numerical
    instability, reported with the time and step. The one-cell allowance is the discrete
    kinetic energy's own error: its facet masses are the donor's, so a facet whose donor turns
    from a dilute to a full cell gains about a cell's kinetic energy in a step (measured, FV,
    set 1, a = 1, dry, 4 cm cells: +0.70 J/m in one step at 0.76 m/s, 3.4 % of M g h0; 0.7 %
    at 2 cm; at 1 cm at most 0.2 % (a = 3), 0.05 % (a = 10)). Comparing the kinetic energy
    with the potential energy released since the start (as before) let a burst in a resting
    deposit pass: 0.44 → 10.3 J/m from t = 0.825 to 0.85 s (speeds 4.3 m/s) in a 2-rank FEM
    run of set 1, a = 3, at 7.14 mm.
    """
    ke = s.kinetic_energy()
    e = ke + s.potential_energy()
    low = getattr(s, "_energy_low", s._pe0)
    allowed = ENERGY_TOL * scale + 0.5 * cell_mass * s.max_speed() ** 2
    if e > low + allowed:
        raise SolverDiverged(
            f"energy growth: kinetic + potential energy {e - low:.4g} J/m above the lowest of"
            f" the run (kinetic energy {ke:.4g} J/m; allowed {allowed:.3g} J/m)",
            s.t, s.n, "u")
    s._energy_low = min(low, e)


class SolverDiverged(RuntimeError):
    """A step produced non-finite fields, violated the bounds or failed to solve."""

    def __init__(self, message: str, t: float, step: int, field_name: str, where=None):
        self.t, self.step, self.field, self.where = t, step, field_name, where
        loc = f" at {where}" if where is not None else ""
        super().__init__(f"t = {t:.4g} s, step {step}: {field_name}{loc}: {message}")


class SubSolveFailed(SolverDiverged):
    """A sub-step's complementarity or friction problem did not converge.

    The step is redone as two half steps, as one whose transport exceeds the Courant limit,
    up to the backend's ``max_halvings`` times (:meth:`FVSolver.step`,
    :meth:`femgran.fem.solver.FEMSolver.step`); then the run stops with the message.
    """

    def __init__(self, message: str, t: float, step: int, field_name: str, where=None):
        self.detail = message
        super().__init__(message, t, step, field_name, where)


@dataclass
class StepInfo:
    """What one step did: iterations, solver counts, timings per phase (s)."""

    iterations: int = 0
    converged: bool = True
    velocity_change: float = 0.0
    lcp_iterations: int = 0
    friction_iterations: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    substeps: int = 1
    frozen_faces: int = 0  # with a fluid: faces whose solid face value was frozen (donor cycling)

    def then(self, second: StepInfo) -> StepInfo:
        """This (half) step followed by ``second``: one step of the caller's Δt."""
        return StepInfo(
            iterations=self.iterations + second.iterations,
            converged=self.converged and second.converged,
            velocity_change=max(self.velocity_change, second.velocity_change),
            lcp_iterations=self.lcp_iterations + second.lcp_iterations,
            friction_iterations=self.friction_iterations + second.friction_iterations,
            timings={k: self.timings.get(k, 0) + second.timings.get(k, 0)
                     for k in set(self.timings) | set(second.timings)},
            substeps=self.substeps + second.substeps,
            frozen_faces=self.frozen_faces + second.frozen_faces,
        )


def halves(solver, dt: float, level: int) -> StepInfo:
    """A step of ``dt`` as two half steps, each halved again where it needs.

    ``solver`` is either backend's (its ``_advance(dt, level)``); the two count as one step of
    the caller's Δt.
    """
    first = solver._advance(0.5 * dt, level + 1)
    n = solver.n
    second = solver._advance(0.5 * dt, level + 1)
    solver.n = n
    return first.then(second)


def check_supported(scene: Scene) -> None:
    """Raise :class:`SceneError` for scene features the FV backend does not model (yet)."""
    errors = []
    if scene.geometry.slope > 0:
        errors.append(
            "geometry.slope: the fv backend's staggered grid is the rectangular channel; use"
            " --backend fem for a sloped bed, or geometry.gravity_angle for rotated gravity"
        )
    if scene.geometry.rotation != 0:
        errors.append(
            f"geometry.rotation: the fv backend's staggered grid is axis-aligned, got"
            f" {scene.geometry.rotation:g} deg; use --backend fem for a rotated channel, or"
            " geometry.gravity_angle for rotated gravity on the axis-aligned grid"
        )
    species = effective_species(scene)
    if len(species) > 1:
        errors += _species_errors(scene, species)
    if scene.physics.rheology != "coulomb":
        errors.append("physics.rheology: the fv backend has constant Coulomb friction only")
    if scene.physics.coulomb != "thesis":
        errors.append(
            f"physics.coulomb: the fv backend uses the thesis's component form, got"
            f" {scene.physics.coulomb!r}; use --set physics.coulomb=thesis"
        )
    if errors:
        raise SceneError(errors, scene.name)


def _species_errors(scene: Scene, species) -> list[str]:
    """What the N-species path (:mod:`femgran.fv.species`) does not model (yet)."""
    errors = []
    if scene.physics.collisions:
        errors.append("physics.collisions: the fv backend's collisional stress is monodisperse;"
                      " use --set physics.collisions=false with several species")
    if scene.numerics.fv.friction != "projection":
        errors.append("numerics.fv.friction: several species need the projection friction")
    if scene.numerics.fv.inflow != "packed":
        errors.append("numerics.fv.inflow: several species have the packed inflow weight only;"
                      " use --set numerics.fv.inflow=packed")
    return errors + mixture_errors(species)


class FVSolver(Stateful):
    """The thesis's staggered finite-volume scheme for a monodisperse scene, dry or in a fluid.

    Attributes:
        grid: the staggered grid.
        c: volume fraction, (nx, ny).
        u, v: face velocities (m/s), (nx + 1, ny) and (nx, ny + 1), walls zero.
        p: packing pressure (Pa), (nx, ny).
        fluid: the ambient fluid's state and sub-steps (:class:`~femgran.fv.fluid.FluidPhase`)
            for ``physics.fluid = "laminar"`` or ``"k-epsilon"``, else None (no fluid unknowns,
            no fluid solve).
        t: simulated time (s); n: steps taken.
    """

    #: what a checkpoint holds (femgran.checkpoint): the fields, the friction impulses (the next
    #: solve's warm start), the clock and the energy budget taken at the first step
    STATE = ("c", "u", "v", "p", "_lam", "t", "n", "dt", "_h", "_pe0", "_scale", "_energy_low",
             "fluid")

    def __new__(cls, scene: Scene):
        """Several (or split) species are solved by :class:`~femgran.fv.species.FVMixture`."""
        if cls is FVSolver and len(effective_species(scene)) > 1:
            from femgran.fv.species import FVMixture

            cls = FVMixture
        return super().__new__(cls)

    def __init__(self, scene: Scene):
        check_supported(scene)
        self.scene = scene
        num = scene.numerics.fv
        self.num = num
        self.grid = Grid.for_channel(scene.geometry.length, scene.geometry.height, num.dx)
        self.dt = num.dt
        self._h = num.dt
        sp_ = scene.species[0]
        self.gamma = sp_.density
        self.c_star = sp_.packing
        fr = scene.physics.friction
        self.tan_phi = math.tan(math.radians(sp_.friction_angle)) if fr else 0.0
        phi_w = scene.boundary.wall_friction_angle
        phi_w = sp_.friction_angle if phi_w is None else phi_w
        walls = scene.boundary.solid_wall
        if walls == "no-slip":  # a wall link that always sticks
            self.tan_phi_wall = math.inf
        elif not fr or walls == "free-slip":
            self.tan_phi_wall = 0.0
        else:
            self.tan_phi_wall = math.tan(math.radians(phi_w))
        alpha = math.radians(scene.geometry.gravity_angle)
        g = scene.physics.gravity
        # buoyancy only (physics.fluid = "buoyancy"): the fluid is at rest with a hydrostatic
        # pressure, ∇p0 = γ0 g, so −c ∇p0 leaves the solids the reduced weight c (γ − γ0) g
        # (thesis 2.9 with u0 = 0, no drag); the inertia stays γ c
        buoy = scene.fluid.density / sp_.density if scene.physics.fluid == "buoyancy" else 0.0
        self.gx = g * math.sin(alpha) * (1.0 - buoy)
        self.gy = -g * math.cos(alpha) * (1.0 - buoy)
        # the gravity of the grains' weight (potential energy, overburden, bed-link load): the
        # momentum's gravity, but reduced in a moving fluid, whose pressure carries γ0 g
        self.weight_gx, self.weight_gy = self.gx, self.gy
        if scene.physics.fluid in MOVING_FLUIDS:
            red = 1.0 - scene.fluid.density / sp_.density
            self.weight_gx, self.weight_gy = self.gx * red, self.gy * red
        xc, yc = self.grid.cell_centres()
        (self.c,) = initial_fractions(scene, xc, yc)
        self.u = np.zeros((self.grid.nx + 1, self.grid.ny))
        self.v = np.zeros((self.grid.nx, self.grid.ny + 1))
        self.p = np.zeros((self.grid.nx, self.grid.ny))
        self.t = 0.0
        self.n = 0
        self.mass0 = self.mass()
        self._lcp_cache: dict = {}
        self._lam = (None, None)  # friction impulses of the last step (warm start)
        self.fluid = None
        if scene.physics.fluid in MOVING_FLUIDS:
            from femgran.fv.fluid import FluidPhase

            self.fluid = FluidPhase(self)

    # ------------------------------------------------------------------------------------------
    # Diagnostics of the state (pure functions of it)
    def mass(self) -> float:
        """Solid mass per metre of depth (kg/m)."""
        return float(self.gamma * self.c.sum() * self.grid.cell_volume)

    def column_height(self) -> np.ndarray:
        """Deposit thickness h(x) = ∫ c dy / c* at the cell centres (m)."""
        return self.c.sum(axis=1) * self.grid.dy / self.c_star

    def kinetic_energy(self) -> float:
        """Kinetic energy per metre of depth (J/m): solid (face masses by donor) and fluid."""
        gr = self.grid
        ui, vi = self.u[1:-1, :], self.v[:, 1:-1]
        mu = self.gamma * gr.upwind_u(self.c, ui) * gr.cell_volume
        mv = self.gamma * gr.upwind_v(self.c, vi) * gr.cell_volume
        ke = float(0.5 * (np.sum(mu * ui**2) + np.sum(mv * vi**2)))
        if self.fluid is not None:
            ke += self.fluid.kinetic_energy(gr, self.c)
        return ke

    def potential_energy(self) -> float:
        """Potential energy −∫ ρ g·x dV per metre of depth (J/m), relative to the origin.

        With a fluid (buoyancy or laminar) the weight is the reduced one, c (γ − γ0) g: the
        mixture's, up to a constant, since c0 = 1 − c.
        """
        xc, yc = self.grid.cell_centres()
        rho = self.gamma * self.c
        return float(-np.sum(rho * (self.weight_gx * xc + self.weight_gy * yc))
                     * self.grid.cell_volume)

    def max_speed(self) -> float:
        """Largest face speed where material moves (donor c above 1 % of c*) (m/s)."""
        gr = self.grid
        ui, vi = self.u[1:-1, :], self.v[:, 1:-1]
        mu = gr.upwind_u(self.c, ui) > 0.01 * self.c_star
        mv = gr.upwind_v(self.c, vi) > 0.01 * self.c_star
        su = np.abs(ui[mu]).max() if mu.any() else 0.0
        sv = np.abs(vi[mv]).max() if mv.any() else 0.0
        return float(max(su, sv))

    # -- the backend interface used by femgran.run ------------------------------------------
    def species_names(self) -> list[str]:
        """Names of the simulated species."""
        return [self.scene.species[0].name]

    def masses(self) -> list[float]:
        """Mass of every simulated species (kg per metre of depth)."""
        return [self.mass()]

    def deposit_profile(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre x (m) and deposit thickness h(x) = ∫ c dy / c* (m)."""
        return self.grid.xc, self.column_height()

    def overshoot(self) -> float:
        """Largest c − c* (≤ 0 when no cell is overfilled)."""
        return float(self.c.max() - self.c_star)

    def corner_pressure(self) -> float:
        """Packing pressure in the bottom-left cell (Pa)."""
        return float(self.p[0, 0])

    def describe(self) -> dict:
        """Run-contract metadata of the discretisation."""
        gr = self.grid
        out = {
            "cells": gr.n_cells,
            "dofs": gr.n_cells * 2 + gr.n_u + gr.n_v,
            "grid": [gr.nx, gr.ny],
            "dx": gr.dx,
            "friction": self.num.friction,
        }
        if self.fluid is not None:
            out["dofs"] += self.fluid.dofs(gr)
            out["fluid"] = self.scene.physics.fluid
        return out

    def layout(self) -> dict[str, np.ndarray]:
        """The grid the state lives on (femgran.checkpoint)."""
        return {"grid": np.array([self.grid.nx, self.grid.ny])}

    def paraview_writer(self, out):
        """A writer of the cell fields as a ParaView time series (VTK image data + .pvd)."""
        from femgran.fv.output import FVParaView

        return FVParaView(self, out)

    def cell_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Face velocities averaged to cell centres (m/s), for output."""
        return self.grid.cell_average(self.u, self.v)

    # ------------------------------------------------------------------------------------------
    def step(self) -> StepInfo:
        """Advance one time step Δt; raises :class:`SolverDiverged` on failure.

        When the corrected velocities would empty a cell faster than the explicit donor-cell
        transport allows (outflow Courant number above 1, which would make c negative), the step
        is redone as two half steps, recursively ``numerics.fv.max_halvings`` times (0: never;
        the run then stops with the Courant number in the message). A step (or half step)
        whose starting velocities already exceed that limit (:meth:`start_courant`) is split
        without being tried: the attempt would be thrown away (measured on the dry set 1,
        a = 3, 1 cm, Δt = 2.5 ms, FEM: all 290 such steps of 600 were halved, and 1 other).
        A step whose packing, friction or joint pressure problem does not converge
        (:class:`SubSolveFailed`) is halved alike, as in the FEM backend.
        """
        if not hasattr(self, "_pe0"):  # the energy budget, from the state the run starts with
            self._pe0 = self.potential_energy() + self.kinetic_energy()
            self._scale = self.mass0 * abs(self.weight_gy) * self.scene.h0 + self.kinetic_energy()
        return self._advance(self.dt, 0)

    def _save(self):
        """The state a step changes, to redo it as two half steps (Courant halving)."""
        return (self.c, self.u.copy(), self.v.copy(), self.p, self._lam, self.t, self.n)

    def _restore(self, state) -> None:
        """Go back to a state from :meth:`_save`."""
        self.c, self.u, self.v, self.p, self._lam, self.t, self.n = state

    def start_courant(self, dt: float) -> float:
        """The outflow Courant number at ``dt`` of the velocities the next step starts from."""
        gr = self.grid
        return float(np.max(np.where(
            self.c > COURANT_TRACE * self.c_star,
            _outflow_courant(gr, self.u[1:-1, :], self.v[:, 1:-1], dt), 0.0)))

    def start_collisional(self, dt: float) -> float:
        """The collisional pressure's step number Θ at ``dt`` of the state the step starts from.

        0 without ``physics.collisions``; cells with c <= EMPTY c* (no p_c) are not counted.
        """
        if not self.scene.physics.collisions:
            return 0.0
        from femgran.closures.kinetic import collisional_number, collisional_shear_rate

        sp_ = self.scene.species[0]
        rate = collisional_shear_rate(self.grid.cell_gradient(self.u, self.v),
                                      self.scene.physics.collisional_rate)
        theta = collisional_number(self.c, rate, sp_.diameter, sp_.restitution, dt,
                                   self.grid.cell_volume)
        return float(np.max(np.where(self.c > EMPTY * self.c_star, theta, 0.0)))

    def _advance(self, dt: float, level: int) -> StepInfo:
        if level < self.num.max_halvings and (self.start_courant(dt) > 1.0 + 1e-9
                                              or self.start_collisional(dt) > COLLISIONAL_LIMIT):
            return halves(self, dt, level)  # the velocities already exceed a limit
        state = self._save()
        fluid_state = self.fluid._save() if self.fluid is not None else None
        t0 = time.perf_counter()
        try:
            if self.fluid is not None:
                return self.fluid.step(self, dt)
            return self._step(dt)
        except (_CourantExceeded, SubSolveFailed) as exc:
            rejected = time.perf_counter() - t0  # the attempt's work, redone as two halves
            if level >= self.num.max_halvings and isinstance(exc, SubSolveFailed):
                raise SolverDiverged(f"{exc.detail}, even at Δt/{2**level}", exc.t, exc.step,
                                     exc.field, exc.where) from None
            if level >= self.num.max_halvings:
                raise SolverDiverged(
                    f"outflow Courant number {exc.courant:.3g} > 1 even at Δt/{2**level}",
                    self.t, self.n, exc.field, _where(self.grid, exc.cell)) from None
            self._restore(state)
            if self.fluid is not None:
                self.fluid._restore(fluid_state)
            info = halves(self, dt, level)
            info.timings["rejected"] = info.timings.get("rejected", 0.0) + rejected
            return info

    def _step(self, dt: float) -> StepInfo:
        gr, num = self.grid, self.num
        self._h = dt  # the (sub)step the internals use
        info = StepInfo()
        tim = info.timings
        c_old = self.c
        floor = MASS_FLOOR * self.gamma * self.c_star
        m_u = np.maximum(self.gamma * gr.to_u(c_old), floor) * gr.cell_volume
        m_v = np.maximum(self.gamma * gr.to_v(c_old), floor) * gr.cell_volume
        u_old, v_old = self.u[1:-1, :].copy(), self.v[:, 1:-1].copy()
        fluxes = self._mass_fluxes(c_old, u_old, v_old)
        coll = self._collisional(c_old) if self.scene.physics.collisions else None
        regularised = num.friction == "regularised"
        projection = num.friction == "projection" and (self.tan_phi > 0 or self.tan_phi_wall > 0)
        uk, vk, pk = u_old.copy(), v_old.copy(), self.p.copy()
        p_load = self._friction_pressure(pk)
        lam_u, lam_v = self._lam
        u0 = v0 = fric = None
        for k in range(1, num.max_iterations + 1):
            t0 = time.perf_counter()
            if u0 is None or regularised:
                # (iii) predictor without pressure; in the projection mode it is linear and
                # computed once, in the regularised mode its friction conductances follow u^k
                u0, v0, aPu, aPv = self._predict(m_u, m_v, u_old, v_old, uk, vk, fluxes, p_load,
                                                 coll)
            t1 = time.perf_counter()
            tim["predictor"] = tim.get("predictor", 0.0) + t1 - t0
            # velocity per unit pressure difference, SIMPLEC's d = ΔV/(a_P − Σ a_nb) = ΔV Δt/m:
            # exact for a uniform correction, where SIMPLE's ΔV/a_P under-corrects by the
            # Courant number (a sliding block then decelerates 10–25 % too slowly)
            du = gr.cell_volume * dt / m_u
            dv = gr.cell_volume * dt / m_v
            gpu = du * (gr.grad_u() @ pk.ravel()).reshape(uk.shape)
            gpv = dv * (gr.grad_v() @ pk.ravel()).reshape(vk.shape)
            us, vs = u0, v0
            if projection:  # Coulomb shear for the current pressure field
                if fric is None:
                    fric = (_chain_operator(gr.links_u(), m_u), _chain_operator(gr.links_v(), m_v))
                us, lam_u, it_u = self._project_friction(
                    u0 - gpu, fric[0], gr.links_u(), p_load, lam_u)
                vs, lam_v, it_v = self._project_friction(
                    v0 - gpv, fric[1], gr.links_v(), p_load, lam_v)
                us, vs = us + gpu, vs + gpv  # the friction impulse, without the pressure
                info.friction_iterations += it_u + it_v
            t2 = time.perf_counter()
            tim["friction"] = tim.get("friction", 0.0) + t2 - t1
            # (vi) the packing switch: pressure for the velocities with friction
            p_new, lcp_it = self._pressure_lcp(us, vs, du, dv, uk, vk, pk)
            info.lcp_iterations += lcp_it
            un = us - du * (gr.grad_u() @ p_new.ravel()).reshape(uk.shape)
            vn = vs - dv * (gr.grad_v() @ p_new.ravel()).reshape(vk.shape)
            tim["pressure"] = tim.get("pressure", 0.0) + time.perf_counter() - t2
            moving_u = gr.upwind_u(c_old, un) > EMPTY * self.c_star
            moving_v = gr.upwind_v(c_old, vn) > EMPTY * self.c_star
            change = max(
                float(np.abs(un - uk)[moving_u].max(initial=0.0)),
                float(np.abs(vn - vk)[moving_v].max(initial=0.0)),
            )
            uk, vk, pk = un, vn, p_new
            p_load = p_load + num.relax_pressure * (self._friction_pressure(pk) - p_load)
            info.iterations = k
            info.velocity_change = change
            if change < num.tol_velocity and k > 1:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport with the corrected velocities
        t3 = time.perf_counter()
        c_new, uk, vk = self._transport(c_old, uk, vk, dt)
        if self.num.inflow == "donor":
            uk, vk = self._hold_unfed(c_new, uk, vk)
        tim["transport"] = time.perf_counter() - t3
        self.t += dt
        self.n += 1
        self._check(c_new, uk, vk, pk)
        info.substeps = 1
        self.c = c_new
        self.u[1:-1, :], self.v[:, 1:-1] = uk, vk
        self.p = pk
        self._lam = (lam_u, lam_v)
        self._check_energy()
        return info

    def _transport(self, c_old, uk, vk, dt, faces=None):
        """(viii) Donor-cell transport of c; returns c and the velocities that carried it.

        ``faces`` replaces the donor values at the faces (the two-phase step freezes some);
        raises _CourantExceeded when an outflow would take more than a cell holds.
        """
        gr = self.grid
        # faces with (almost) no material on either side carry no momentum: reset them, or
        # massless velocities grow without bound; a face with material on one side only keeps
        # its velocity (the top half of a falling top cell moves with it)
        uk = np.where(gr.to_u(c_old) > EMPTY * self.c_star, uk, 0.0)
        vk = np.where(gr.to_v(c_old) > EMPTY * self.c_star, vk, 0.0)
        if faces is None:
            flux_u = uk * gr.upwind_u(c_old, uk)
            flux_v = vk * gr.upwind_v(c_old, vk)
        else:
            flux_u, flux_v = uk * faces[0], vk * faces[1]
        courant = np.where(c_old > COURANT_TRACE * self.c_star, _outflow_courant(gr, uk, vk, dt),
                           0.0)
        if courant.max() > 1.0 + 1e-9:
            at = np.unravel_index(np.argmax(courant), courant.shape)
            raise _CourantExceeded(float(courant.max()), at)
        c_new = c_old - dt / gr.cell_volume * gr.divergence(flux_u, flux_v)
        return c_new, uk, vk

    def _hold_unfed(self, c, uk, vk):
        """The velocities of the faces that carry no material held to their cell's motion.

        A face whose donor cell (for its direction, in the fractions ``c``) holds at most
        EMPTY c* while the cell it points into holds material carries no flux, and no kinetic
        energy (:meth:`kinetic_energy` weighs faces by their donor), but its momentum equation
        has the mean mass of its two cells and nothing resists it unless that cell is packed: it
        fell freely for as long as the run lasted (set 1, a = 3, 2 cm, Δt = 5 ms, k–ε air:
        32–37 faces on the top of the resting deposit at 4.3 m/s at t = 1 s and 6.7 m/s at
        1.8 s; their drag drove the air at 1.5–2.2 m/s, which kept dilute surface cells moving
        at 6–35 cm/s). Its control volume's material is the upper half of that cell: the face's
        speed is limited to the cell's own motion the same way, the velocity of its opposite face
        when it has the same sign, else zero (a cell at rest, or the wall). A falling top cell
        keeps its top face at its fall speed; no speed is raised. Applied to the state after
        the transport, so the fluxes and the pressure problem are those of the step; only with
        ``numerics.fv.inflow = "donor"`` (alone, with the packed inflow weight, the dilute
        cells above packed ones kept the deposit creeping instead).
        """
        return (_hold_unfed_axis(uk, c, EMPTY * self.c_star, 0),
                _hold_unfed_axis(vk, c, EMPTY * self.c_star, 1))

    def _predict(self, m_u, m_v, u_old, v_old, uk, vk, fluxes, p_load, coll=None):
        """Both momentum predictors without pressure (and without projected friction)."""
        Au, bu, aPu = self._predictor_u(m_u, u_old, uk, fluxes, p_load, coll)
        Av, bv, aPv = self._predictor_v(m_v, v_old, vk, fluxes, p_load, coll)
        alpha = self.num.relax_velocity
        if alpha < 1.0 and self.num.friction == "regularised":
            bu = bu + (1.0 - alpha) / alpha * aPu * uk
            bv = bv + (1.0 - alpha) / alpha * aPv * vk
        u0 = _solve_momentum(Au, bu.ravel(), uk.ravel()).reshape(uk.shape)
        v0 = _solve_momentum(Av, bv.ravel(), vk.ravel()).reshape(vk.shape)
        return u0, v0, aPu, aPv

    # ------------------------------------------------------------------------------------------
    def _friction_pressure(self, p):
        if self.num.friction_pressure == "packing":
            return p
        # overburden: weight of the grains above each cell centre (column sum from the top)
        w = self.gamma * self.c * (-self.weight_gy) * self.grid.dy
        above = np.cumsum(w[:, ::-1], axis=1)[:, ::-1] - 0.5 * w
        return np.maximum(p, above)

    def _hybrid(self, F, D):
        """Patankar's hybrid coefficients of a face with flux F (toward +) and conductance D."""
        east = np.maximum.reduce([-F, D - 0.5 * F, np.zeros_like(F)])
        west = np.maximum.reduce([F, D + 0.5 * F, np.zeros_like(F)])
        return east, west

    def _link_tan(self, links: Links) -> np.ndarray:
        """Friction coefficient of every link: tan φ inside, the wall's (inf: no-slip) at walls."""
        return np.where(links.b >= 0, self.tan_phi, self.tan_phi_wall)

    def _link_diffusion(self, vel, links: Links, p_fric):
        """Regularised-sign Coulomb shear as link conductances (kg/s): τ = p tanφ S_δ(Δu)."""
        flat = vel.ravel()
        ua = flat[links.a]
        ub = np.where(links.b >= 0, flat[np.maximum(links.b, 0)], 0.0)
        p_link = self._link_load(p_fric, links)
        tan = self._link_tan(links)
        stiff = 1.0e6 * self.gamma * self.c_star * self.grid.cell_volume / self._h
        cond = np.where(np.isinf(tan), 0.0, tan) * p_link * links.area / np.sqrt(
            (ua - ub) ** 2 + self.num.sign_width**2)
        return np.where(np.isinf(tan), stiff, cond)  # a no-slip wall: a stiff link

    def _collisional(self, c):
        """Kinetic-theory stress of the thesis (2.21–2.24) from the last step's velocities.

        μ_c = γ d f_b(c, e) √T and p_c = γ f_a(c, e) T with T = (d γ̇)², at cell centres
        (corners by the mean of four cells). The stress divergence ∂_j[μ_c(∂_j u_i + ∂_i u_j)]
        is split: ∂_j(μ_c ∂_j u_i) implicit (Patankar conductances), ∂_j(μ_c ∂_i u_j) and
        −∂_i p_c explicit, as Patankar's lagged sources.
        """
        from femgran.closures.kinetic import (
            collisional_pressure,
            collisional_shear_rate,
            collisional_viscosity,
            granular_temperature,
        )

        gr = self.grid
        sp_ = self.scene.species[0]
        u, v = self.u, self.v
        grad = gr.cell_gradient(u, v)
        temp = granular_temperature(
            collisional_shear_rate(grad, self.scene.physics.collisional_rate), sp_.diameter)
        has = c > EMPTY * self.c_star
        mu = np.where(has, collisional_viscosity(c, temp, sp_.diameter, sp_.density,
                                                 sp_.restitution), 0.0)
        pc = np.where(has, collisional_pressure(c, temp, sp_.density, sp_.restitution), 0.0)
        pad = np.pad(mu, 1, mode="edge")
        mu_corner = 0.25 * (pad[:-1, :-1] + pad[1:, :-1] + pad[:-1, 1:] + pad[1:, 1:])
        # explicit sources per control volume (N/m): transposed viscous part and −∇p_c
        dudx = grad[..., 0, 0]
        dvdy = grad[..., 1, 1]
        dvdx_c = np.zeros((gr.nx + 1, gr.ny + 1))  # ∂v/∂x at corners (walls: zero)
        dvdx_c[1:-1, :] = (v[1:, :] - v[:-1, :]) / gr.dx
        dudy_c = np.zeros((gr.nx + 1, gr.ny + 1))  # ∂u/∂y at corners
        dudy_c[:, 1:-1] = (u[:, 1:] - u[:, :-1]) / gr.dy
        tx = mu * dudx  # μ ∂u/∂x at cells
        ty = mu * dvdy
        cx = mu_corner * dvdx_c  # μ ∂v/∂x at corners
        cy = mu_corner * dudy_c
        vol = gr.cell_volume
        src_u = vol * ((tx[1:, :] - tx[:-1, :]) / gr.dx + (cx[1:-1, 1:] - cx[1:-1, :-1]) / gr.dy
                       - (pc[1:, :] - pc[:-1, :]) / gr.dx)
        src_v = vol * ((ty[:, 1:] - ty[:, :-1]) / gr.dy + (cy[1:, 1:-1] - cy[:-1, 1:-1]) / gr.dx
                       - (pc[:, 1:] - pc[:, :-1]) / gr.dy)
        return {"mu": mu, "mu_corner": mu_corner, "pc": pc, "source_u": src_u,
                "source_v": src_v}

    def _mass_fluxes(self, c, u_int, v_int):
        """Mass fluxes γ ĉ u (kg/m^2/s) through all scalar-cell faces, walls included (zero)."""
        gr = self.grid
        gu = np.zeros((gr.nx + 1, gr.ny))
        gv = np.zeros((gr.nx, gr.ny + 1))
        gu[1:-1, :] = self.gamma * gr.upwind_u(c, u_int) * u_int
        gv[:, 1:-1] = self.gamma * gr.upwind_v(c, v_int) * v_int
        return gu, gv

    def _predictor_u(self, m, u_old, uk, fluxes, p_fric, coll=None):
        """Momentum predictor of u on its staggered control volumes (Patankar, A.2).

        The convective fluxes through the control-volume faces are the means of the mass fluxes
        of the two scalar faces they join, so that the face masses obey the same continuity as
        the cells and a_P = Σ a_nb + ρ°ΔV/Δt keeps momentum of material entering empty faces.
        """
        gr = self.grid
        gu, gv = fluxes
        Fe = 0.5 * (gu[1:-1, :] + gu[2:, :]) * gr.dy
        Fw = 0.5 * (gu[:-2, :] + gu[1:-1, :]) * gr.dy
        Fn = 0.5 * (gv[:-1, 1:] + gv[1:, 1:]) * gr.dx
        Fs = 0.5 * (gv[:-1, :-1] + gv[1:, :-1]) * gr.dx
        De = Dw = Dn = Ds = np.zeros_like(Fe)
        if coll is not None:  # collisional viscosity: conductances of the u control volume
            mu, mu_corner = coll["mu"], coll["mu_corner"]
            De, Dw = mu[1:, :] * gr.dy / gr.dx, mu[:-1, :] * gr.dy / gr.dx
            Dn = mu_corner[1:-1, 1:] * gr.dx / gr.dy
            Ds = mu_corner[1:-1, :-1] * gr.dx / gr.dy
            Dn[:, -1] = 0.0  # lid and bed: the solids slip (zero tangential stress)
            Ds[:, 0] = 0.0
        aE, aW = self._hybrid(Fe, De)[0], self._hybrid(Fw, Dw)[1]
        aN, aS = self._hybrid(Fn, Dn)[0], self._hybrid(Fs, Ds)[1]
        extra = None
        if self.num.friction == "regularised":
            extra = self._link_diffusion(uk, gr.links_u(), p_fric)
        b = m / self._h * u_old + m * self.gx
        if coll is not None:
            b = b + coll["source_u"]
        return self._assemble(m, aE, aW, aN, aS, b, gr.links_u(), extra)

    def _predictor_v(self, m, v_old, vk, fluxes, p_fric, coll=None):
        """Momentum predictor of v on its staggered control volumes (as :meth:`_predictor_u`)."""
        gr = self.grid
        gu, gv = fluxes
        Fn = 0.5 * (gv[:, 1:-1] + gv[:, 2:]) * gr.dx
        Fs = 0.5 * (gv[:, :-2] + gv[:, 1:-1]) * gr.dx
        Fe = 0.5 * (gu[1:, :-1] + gu[1:, 1:]) * gr.dy
        Fw = 0.5 * (gu[:-1, :-1] + gu[:-1, 1:]) * gr.dy
        De = Dw = Dn = Ds = np.zeros_like(Fe)
        if coll is not None:  # collisional viscosity: conductances of the v control volume
            mu, mu_corner = coll["mu"], coll["mu_corner"]
            Dn, Ds = mu[:, 1:] * gr.dx / gr.dy, mu[:, :-1] * gr.dx / gr.dy
            De = mu_corner[1:, 1:-1] * gr.dy / gr.dx
            Dw = mu_corner[:-1, 1:-1] * gr.dy / gr.dx
            De[-1, :] = 0.0  # side walls: the solids slip
            Dw[0, :] = 0.0
        aE, aW = self._hybrid(Fe, De)[0], self._hybrid(Fw, Dw)[1]
        aN, aS = self._hybrid(Fn, Dn)[0], self._hybrid(Fs, Ds)[1]
        extra = None
        if self.num.friction == "regularised":
            extra = self._link_diffusion(vk, gr.links_v(), p_fric)
        b = m / self._h * v_old + m * self.gy
        if coll is not None:
            b = b + coll["source_v"]
        return self._assemble(m, aE, aW, aN, aS, b, gr.links_v(), extra)

    def _assemble(self, m, aE, aW, aN, aS, b, links: Links, extra):
        """Sparse matrix of a_P φ_P = Σ a_nb φ_nb + b (5-point, C order), with relaxation.

        Returns the matrix (with Patankar's implicit under-relaxation a_P/α on the diagonal),
        the pressure-free right-hand side b (the caller adds −ΔV ∂p and (1 − α)/α a_P φ^k) and
        the unrelaxed a_P.

        Neighbours beyond the dof block are walls: across the wall normal to the component they
        are the fixed zero velocity (their coefficient stays in a_P), along the tangential walls
        the caller has already dropped them (zero gradient).
        """
        nxf, nyf = m.shape
        aP = m / self._h + aE + aW + aN + aS  # Patankar: a_P = Σ a_nb + ρ°ΔV/Δt
        n = nxf * nyf
        idx = np.arange(n).reshape(nxf, nyf)
        pairs = (
            (aE[:-1, :], idx[:-1, :], idx[1:, :]),
            (aW[1:, :], idx[1:, :], idx[:-1, :]),
            (aN[:, :-1], idx[:, :-1], idx[:, 1:]),
            (aS[:, 1:], idx[:, 1:], idx[:, :-1]),
        )
        rows = np.concatenate([idx.ravel()] + [r.ravel() for _, r, _ in pairs])
        cols = np.concatenate([idx.ravel()] + [c.ravel() for _, _, c in pairs])
        vals = np.concatenate([aP.ravel()] + [-a.ravel() for a, _, _ in pairs])
        A = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        if extra is not None:  # regularised Coulomb shear: implicit link conductances
            A = A + links.C.T @ sp.diags(extra) @ links.C
            aP = aP + (abs(links.C).T @ extra).reshape(aP.shape)
        alpha = self.num.relax_velocity
        if alpha < 1.0 and self.num.friction == "regularised":  # Patankar's implicit relaxation
            A = A + sp.diags(((1.0 - alpha) / alpha * aP).ravel())
        return A, b, aP

    def _project_friction(self, vel, op, links: Links, p_fric, lam0):
        """Coulomb shear as bounded link impulses: min ½λᵀCM⁻¹Cᵀλ + λᵀCu*, |λ| <= Λ."""
        A, minv = op
        p_link = self._link_load(p_fric, links)
        tan = self._link_tan(links)
        finite = np.where(np.isinf(tan), 0.0, tan)
        bound = np.where(np.isinf(tan), np.inf, self._h * finite * p_link * links.area)
        if not np.any(bound > 0):
            return vel, None, 0
        flat = vel.ravel()
        res = solve_box_qp(A, links.C @ flat, -bound, bound, x0=lam0, tridiagonal=True,
                           grad_tol=FRICTION_TOL * self.num.tol_velocity,
                           max_iterations=friction_iterations(self.grid))
        if not res.converged:
            raise SubSolveFailed(
                f"friction projection did not converge (KKT error {res.kkt_error:.2e})",
                self.t, self.n, "friction")
        out = flat + minv * (links.CT @ res.x)
        return out.reshape(vel.shape), res.x, res.iterations

    def _link_load(self, p_fric, links: Links) -> np.ndarray:
        """Pressure (Pa) that loads each friction link, at the link's position.

        Inner links sit on a cell corner line: the mean of their four cells. A bed link sits
        half a cell below its cells' centres: their mean plus the weight of that half cell.
        """
        p = _link_pressure(p_fric, links)
        if links is self.grid.links_u():
            nxu, ny = self.grid.nx - 1, self.grid.ny
            bed = np.arange(nxu) * (ny + 1)  # first link of every chain
            w = self.gamma * self.c * (-self.weight_gy) * self.grid.dy
            p = p.copy()
            p[bed] += 0.25 * (w[:-1, 0] + w[1:, 0])
        return p

    def _check_energy(self):
        check_energy(self, self._scale, self.gamma * self.c_star * self.grid.cell_volume)

    def _pressure_lcp(self, hat_u, hat_v, du, dv, uk, vk, pk):
        """The packing switch: p >= 0 ⊥ (c* − c)ΔV/(c*Δt) + Σ_f A ω_f u_f(p) >= 0."""
        gr = self.grid
        # donor weights seen by each side of a face: the donor cell sees its exact outflow
        # c_up/c*; the receiving cell sees c_up/c*, or 1 when it is packed, because a face
        # falling onto a packed cell from an emptier one carries the upper half of that cell's
        # weight, which its pressure must hold (p = ρ g Δy/2 at a top cell's centre). Inflow is
        # then over-counted, never under-counted, so no cell can overfill.
        c, cs = self.c, self.c_star
        packed = (c >= PACKED * cs).astype(float)
        inflow = self.num.inflow
        wu_lo, wu_hi = _side_weights(c[:-1, :], c[1:, :], packed[:-1, :], packed[1:, :], uk, cs,
                                     inflow)
        wv_lo, wv_hi = _side_weights(c[:, :-1], c[:, 1:], packed[:, :-1], packed[:, 1:], vk, cs,
                                     inflow)
        (Du_lo, Du_hi), (Dv_lo, Dv_hi) = gr.div_u_sides(), gr.div_v_sides()
        # L = −Σ (D_lo diag(ω_lo d) + D_hi diag(ω_hi d)) G over the u and v faces
        fl = gr.face_laplacian()
        L = [[fl.block((wu_lo * du, wu_hi * du, wv_lo * dv, wv_hi * dv))]]
        r = (self.c_star - self.c) / (self.c_star * self._h) * gr.cell_volume
        q = (r.ravel() + Du_lo @ (wu_lo * hat_u).ravel() + Du_hi @ (wu_hi * hat_u).ravel()
             + Dv_lo @ (wv_lo * hat_v).ravel() + Dv_hi @ (wv_hi * hat_v).ravel())
        diag = fl.diagonal(L)
        cand = diag > 1e-12 * diag.max(initial=0.0)  # cells that a flux can reach
        p = np.zeros(gr.n_cells)
        if not cand.any():
            return p.reshape(pk.shape), 0
        Lc = fl.matrix(L, rows=cand)
        res = solve_box_qp(Lc, q[cand], np.zeros(cand.sum()), np.full(cand.sum(), np.inf),
                           x0=pk.ravel()[cand],
                           grad_tol=PACKING_TOL * gr.cell_volume / self._h,
                           cache=self._lcp_cache)
        if not res.converged:
            raise SubSolveFailed(
                f"packing complementarity did not converge (KKT error {res.kkt_error:.2e})",
                self.t, self.n, "p")
        p[cand] = res.x
        return p.reshape(pk.shape), res.iterations

    def _check(self, c, u, v, p, fluid=None):
        """Finiteness and bounds of a step's new fields, before they replace the state."""
        gr = self.grid
        fields = [("c", c), ("u", u), ("v", v), ("p", p)]
        if fluid is not None:
            fields += [("u0", fluid[0]), ("v0", fluid[1]), ("p0", fluid[2])]
        for name, arr in fields:
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[0]
                raise SolverDiverged("non-finite value", self.t, self.n, name, _where(gr, bad))
        over = c.max() - self.c_star
        if over > BOUNDS_TOL * self.c_star:
            at = np.unravel_index(np.argmax(c), c.shape)
            raise SolverDiverged(
                f"volume fraction {c.max():.4f} above the packing c* = {self.c_star:g} beyond"
                f" {BOUNDS_TOL:.0%}", self.t, self.n, "c", _where(gr, at))
        if c.min() < -BOUNDS_TOL * self.c_star:
            at = np.unravel_index(np.argmin(c), c.shape)
            raise SolverDiverged(
                f"negative volume fraction {c.min():.3g} (time step too large for the"
                " donor-cell transport?)", self.t, self.n, "c", _where(gr, at))


def friction_iterations(grid: Grid) -> int:
    """Active-set iterations allowed to a friction projection on ``grid``.

    :data:`FRICTION_ITERATIONS`, or one per link of the grid's longest chain when that is more.
    """
    return max(FRICTION_ITERATIONS, grid.nx + 1, grid.ny + 1)


def _where(grid: Grid, idx) -> str:
    i, j = int(idx[0]), int(idx[1])
    return f"cell ({i}, {j}), x = {(i + 0.5) * grid.dx:.4f} m, y = {(j + 0.5) * grid.dy:.4f} m"


def _solve_momentum(A, b, x0):
    """The momentum predictor's linear solve: BiCGSTAB with a Jacobi preconditioner.

    The matrix is a diagonally dominant M-matrix (a_P = Σ a_nb + ρ°ΔV/Δt), for which this
    converges in a few dozen iterations: 5 ms against 45 ms for SuperLU on the thesis grid
    (17 640 cells, measured); a direct solve is the fallback.
    """
    A = A.tocsr()
    M = sp.diags(1.0 / A.diagonal())
    x, info = spla.bicgstab(A, b, x0=x0, rtol=1e-12, atol=0.0, M=M, maxiter=2000)
    if info != 0 or not np.all(np.isfinite(x)):
        x = spla.spsolve(A.tocsc(), b)
    return x


def _hold_unfed_axis(vel, c, empty: float, axis: int):
    """:meth:`FVSolver._hold_unfed` for the interior faces ``vel`` normal to ``axis``.

    ``empty`` is the donor content (EMPTY c*) at or below which a face carries nothing.
    """
    n = c.shape[axis]
    lo, hi = np.take(c, np.arange(n - 1), axis=axis), np.take(c, np.arange(1, n), axis=axis)
    donor = np.where(vel >= 0.0, lo, hi)
    unfed = (donor <= empty) & (0.5 * (lo + hi) > empty) & (vel != 0.0)
    if not unfed.any():
        return vel
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 1)
    walls = np.pad(vel, pad)  # the walls' zero normal velocity at both ends
    m = vel.shape[axis]
    beyond_hi = np.take(walls, np.arange(2, m + 2), axis=axis)  # far face of the high cell
    beyond_lo = np.take(walls, np.arange(0, m), axis=axis)  # far face of the low cell
    held = np.where(vel > 0.0, np.minimum(np.maximum(beyond_hi, 0.0), vel),
                    np.maximum(np.minimum(beyond_lo, 0.0), vel))
    return np.where(unfed, held, vel)


def _side_weights(c_lo, c_hi, packed_lo, packed_hi, vel, c_star, inflow: str = "packed"):
    """Donor weights of each face as seen by its low-index and high-index cells.

    The donor sees c_up/c*; the receiving cell the same, or 1 where it is packed — with
    ``inflow = "packed"`` for every donor, with ``"donor"`` only for an empty donor (c_up <=
    EMPTY c*), whose face carries nothing (``numerics.fv.inflow``).
    """
    forward = vel >= 0.0  # the low-index cell is the donor
    c_up = np.where(forward, c_lo, c_hi) / c_star
    if inflow == "donor":
        fed = c_up > EMPTY
        packed_lo, packed_hi = np.where(fed, 0.0, packed_lo), np.where(fed, 0.0, packed_hi)
    w_lo = np.where(forward, c_up, np.maximum(c_up, packed_lo))
    w_hi = np.where(forward, np.maximum(c_up, packed_hi), c_up)
    return w_lo, w_hi


def _chain_operator(links: Links, mass: np.ndarray):
    """C M⁻¹ Cᵀ of the friction links and M⁻¹ (:meth:`~femgran.fv.grid.Links.chain_operator`)."""
    minv = 1.0 / mass.ravel()
    return links.chain_operator(minv), minv


def _link_pressure(p_fric: np.ndarray, links: Links) -> np.ndarray:
    """Mean friction pressure of the (up to four) cells that load each link."""
    return links.mean @ p_fric.ravel()
