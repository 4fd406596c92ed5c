"""The ambient fluid of the finite-volume reference: the two-phase model (2.25)–(2.27).

One solid species in a Newtonian fluid that fills the closed box, c0 = 1 − c:

    ∂(ρ0 u0)/∂t + ∇·(ρ0 u0 u0) = ρ0 g − c0 ∇p0 + ∂_j[μ0 (∂_j u0i + ∂_i u0j)] − K (u0 − u)   (2.26)
    ∂(ρ u)/∂t + ∇·(ρ u u)     = ρ g − ∇p + Coulomb (+ collisional) − c ∇p0 + K (u0 − u)  (2.27)

with ρ0 = c0 γ0, ρ = c γ, K the thesis's drag function (2.41–2.43,
:func:`femgran.closures.drag.drag_function`) and the fluid pressure as the interface pressure
(thesis §2.2.1). Walls (§3.2): zero normal flux for both phases; fluid no-slip (the half-cell
conductance 2 μ0 A/Δ of the tangential wall) or free-slip (``boundary.fluid_wall``).

One step, as the thesis's (i)–(xi) with both phases coupled where they are stiff:

(i)    K from the last step's slip (lagged: one drag function per step, the drag itself
       implicit);
(ii–iii) momentum predictors of both phases as one coupled system per velocity component,
       [[A0 + KΔV, −KΔV], [−KΔV, A + KΔV]] (u0, u) = (b0, b): Patankar hybrid
       convection–diffusion with a_P = Σ a_nb + ρ°ΔV/Δt for each phase, gravity, buoyancy
       −cα ∇p0 of the last step (incremental in p0, so that a fluid at rest stays exactly at
       rest), ∂_j(μ0 ∂_i u0j) lagged; solved by BiCGSTAB with the exact 2×2 per-face inverse as
       preconditioner;
(iii)  Coulomb friction on the solid as bounded link impulses (the dry scheme's projection),
       with the per-face effective mass m + m0 κ/(m0 + κ) of a solid dragging its fluid, the
       fluid following by κ/(m0 + κ) of the solid's change (κ = K ΔV Δt);
(v–vi) the fluid and packing pressures together as one complementarity problem: p0 free with
       the mixture constraint Σ_f A [(1 − c̄) u0 + ĉ u]_f = 0, and p >= 0 ⊥ the packing rows
       of the dry scheme. ĉ u is the solid's donor-cell flux exactly as the transport uses it
       and 1 − c̄ (the mean of the face's two cells) the fluid's face fraction, so that
       c0 := 1 − c obeys the fluid's own continuity ∂c0/∂t + ∇·(c0 u0) = 0. The velocities
       respond to both pressures through the per-face 2×2 response
       R = ΔVΔt [[m0 + κ, −κ], [−κ, m + κ]]⁻¹ (SIMPLEC: exact for a uniform correction). The
       fluid pressure is fixed to zero in the top-left cell (the box is closed);
(viii) donor-cell transport of c (the dry scheme's);
(x)    with ``physics.fluid = "k-epsilon"``, k and ε (:mod:`femgran.fv.turbulence`); μ0 + μT
       then replaces μ0 in the fluid's stress (laminar: μT = 0).
Friction and pressures are iterated (block Gauss–Seidel) until both velocities change by less
than ``numerics.fv.tol_velocity`` and the donor cells of the final solid velocity are those the
pressure problem assumed (else the mixture constraint would not hold after the transport). A
face whose solid velocity hovers about zero can change its donor from iterate to iterate
forever; after ``FREE_DONOR_ITERATIONS`` such a face takes the face value min(c_lo, c_hi) for
the rest of the step, which does not depend on the direction and cannot empty a cell.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femgran.checkpoint import Stateful
from femgran.closures.drag import drag_function, slip_speed
from femgran.fv.lcp import solve_box_qp

__all__ = ["FluidPhase", "FaceCoupling"]


@dataclass
class FaceCoupling:
    """Per-face masses, drag and pressure response of one velocity component (interior faces).

    Attributes:
        c: solid fraction at the face (mean of its two cells); the fluid's is 1 − c.
        m: solid mass (kg/m, floored as in the dry scheme); m0: fluid mass γ0 (1 − c) ΔV.
        kappa: K ΔV Δt (kg/m), zero where no solid is carried (the dry scheme's EMPTY test).
        free: the face carries solid (the dry scheme's EMPTY test); elsewhere the solid
            velocity is zero.
        a0, b0: fluid velocity per unit gradient of p0 and of p (m²s/kg... per Pa/m).
        a1, b1: solid velocity per unit gradient of p0 and of p.
        m_eff: solid mass seen by a friction impulse, m + m0 κ/(m0 + κ).
        follow: κ/(m0 + κ), the fluid's share of a solid velocity change.
    """

    c: np.ndarray
    m: np.ndarray
    m0: np.ndarray
    kappa: np.ndarray
    free: np.ndarray
    a0: np.ndarray
    b0: np.ndarray
    a1: np.ndarray
    b1: np.ndarray
    m_eff: np.ndarray
    follow: np.ndarray


def face_coupling(c_face, m, gamma0, kappa, live, vol, dt) -> FaceCoupling:
    """The per-face 2×2 response of both phases to the pressure gradients.

    With δ(u0, u) = R (F0, F) for forces per face (F0, F) = −ΔV (c0 ∇p0, c ∇p0 + ∇p) and
    R = Δt [[m0 + κ, −κ], [−κ, m + κ]]⁻¹, the velocities are u0 = û0 − a0 ∇p0 − b0 ∇p and
    u = û − a1 ∇p0 − b1 ∇p. Where no solid is carried only the fluid responds.

    Args:
        c_face: solid volume fraction at the faces (-).
        m: solid face mass (kg/m).
        gamma0: fluid density γ0 (kg/m³).
        kappa: K ΔV Δt at the faces (kg/m).
        live: faces that carry solid.
        vol: control volume ΔV (m²).
        dt: time step Δt (s).

    Returns:
        A :class:`FaceCoupling`.
    """
    c0 = 1.0 - c_face
    m0 = gamma0 * c0 * vol
    kappa = np.where(live, kappa, 0.0)
    free = live
    det = m0 * m + kappa * (m0 + m)
    r00 = np.where(free, vol * dt * (m + kappa) / det, vol * dt / (m0 + kappa))
    r01 = np.where(free, vol * dt * kappa / det, 0.0)
    r11 = np.where(free, vol * dt * (m0 + kappa) / det, 0.0)
    return FaceCoupling(
        c=c_face, m=m, m0=m0, kappa=kappa, free=free,
        a0=r00 * c0 + r01 * c_face, b0=r01, a1=r01 * c0 + r11 * c_face, b1=r11,
        m_eff=det / (m0 + kappa), follow=np.where(free, kappa / (m0 + kappa), 0.0),
    )


class FluidPhase(Stateful):
    """State and sub-steps of the ambient fluid of the two-phase model (thesis 2.26).

    The owning :class:`~femgran.fv.solver.FVSolver` delegates its step to :meth:`step`; the
    solid's own sub-steps (predictor matrices, friction projection, donor weights, transport,
    checks) are the dry scheme's.

    Attributes:
        u0, v0: fluid face velocities (m/s), shapes as the solid's, walls zero.
        p0: fluid pressure (Pa) at the cell centres, zero in the top-left cell.
        mixture_residual: after each step, the largest |Σ_f A [(1 − c̄) u0 + ĉ u]_f| Δt/ΔV over
            the cells, ĉ the face value of the transport: the fraction of a cell's volume the
            mixture gained or lost in the step (zero up to the pressure solver's tolerance).
    """

    #: what a checkpoint holds (femgran.checkpoint)
    STATE = ("u0", "v0", "p0", "mixture_residual", "_initialised", "turbulence")

    def __init__(self, solver):
        scene = solver.scene
        gr = solver.grid
        self.gamma0 = scene.fluid.density
        self.mu0 = scene.fluid.viscosity
        self.diameter = scene.species[0].diameter
        self.no_slip = scene.boundary.fluid_wall == "no-slip"
        self.u0 = np.zeros((gr.nx + 1, gr.ny))
        self.v0 = np.zeros((gr.nx, gr.ny + 1))
        self.ref = gr.ny - 1  # the top-left cell, where p0 = 0
        xc, yc = gr.cell_centres()
        # hydrostatic start, ∇p0 = γ0 g
        self.p0 = self.gamma0 * (solver.gx * (xc - xc[0, -1]) + solver.gy * (yc - yc[0, -1]))
        self.mixture_residual = 0.0
        self._lcp_cache: dict = {}
        self._initialised = False
        self.turbulence = None  # k–ε (physics.fluid = "k-epsilon"), femgran.fv.turbulence
        if scene.physics.fluid == "k-epsilon":
            from femgran.fv.turbulence import KEpsilon

            self.turbulence = KEpsilon(gr, self.gamma0, self.mu0)

    # ------------------------------------------------------------------------------------------
    # State for the backend interface
    def _save(self):
        """A copy of the fluid state (for a step that is redone as two half steps)."""
        turb = self.turbulence._save() if self.turbulence is not None else None
        return self.u0.copy(), self.v0.copy(), self.p0.copy(), self.mixture_residual, turb

    def _restore(self, state) -> None:
        """Go back to a state from :meth:`_save`."""
        self.u0, self.v0, self.p0, self.mixture_residual, turb = state
        if turb is not None:
            self.turbulence._restore(turb)

    def dofs(self, grid) -> int:
        """Fluid unknowns: both velocity components and the pressure (and k, ε)."""
        extra = self.turbulence.dofs() if self.turbulence is not None else 0
        return grid.n_u + grid.n_v + grid.n_cells + extra

    def kinetic_energy(self, grid, c, u0=None, v0=None) -> float:
        """Kinetic energy of the fluid per metre of depth (J/m), face masses γ0 (1 − c) ΔV."""
        u0 = self.u0[1:-1, :] if u0 is None else u0
        v0 = self.v0[:, 1:-1] if v0 is None else v0
        mu = self.gamma0 * (1.0 - grid.to_u(c)) * grid.cell_volume
        mv = self.gamma0 * (1.0 - grid.to_v(c)) * grid.cell_volume
        return float(0.5 * (np.sum(mu * u0**2) + np.sum(mv * v0**2)))

    def cell_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Fluid face velocities averaged to the cell centres (m/s)."""
        return 0.5 * (self.u0[1:, :] + self.u0[:-1, :]), 0.5 * (self.v0[:, 1:] + self.v0[:, :-1])

    # ------------------------------------------------------------------------------------------
    def step(self, s, dt: float):
        """One step of both phases (see the module docstring); returns a StepInfo."""
        if not self._initialised:
            self._initialise_pressures(s, dt)
        return self._step(s, dt)

    def _initialise_pressures(self, s, dt: float) -> None:
        """Pressures consistent with the initial state, by steps whose motion is discarded.

        The predictors carry the last step's pressures (incremental projection); the initial
        p = 0 of the solid would make the first predictor let the grains fall, and the fluid's
        viscous stress near no-slip walls would turn part of that into a motion that the
        projection cannot remove. Two steps from the initial state, of which only p0 and p are
        kept, make the first real step start from the static balance.
        """
        state = (s.c, s.u.copy(), s.v.copy(), s._lam, s.t, s.n)
        fluid = self._save()
        for _ in range(INITIAL_PRESSURE_STEPS):
            self._step(s, dt)
            p, p0 = s.p, self.p0
            s.c, s.u, s.v, s._lam, s.t, s.n = state[0], state[1].copy(), state[2].copy(), *state[3:]
            self._restore(fluid)
            s.p, self.p0 = p, p0
            state = (s.c, s.u.copy(), s.v.copy(), s._lam, s.t, s.n)
            fluid = self._save()
        self._initialised = True

    def _step(self, s, dt: float):
        from femgran.fv.solver import EMPTY, MASS_FLOOR, StepInfo

        gr, num = s.grid, s.num
        s._h = dt
        info = StepInfo()
        tim = info.timings
        t0 = time.perf_counter()
        c_old = s.c
        vol = gr.cell_volume
        floor = MASS_FLOOR * s.gamma * s.c_star
        m_u = np.maximum(s.gamma * gr.to_u(c_old), floor) * vol
        m_v = np.maximum(s.gamma * gr.to_v(c_old), floor) * vol
        u_old, v_old = s.u[1:-1, :].copy(), s.v[:, 1:-1].copy()
        w_old, z_old = self.u0[1:-1, :].copy(), self.v0[:, 1:-1].copy()
        # (i) the drag function of the last step's slip
        k_u, k_v = self._drag(c_old, s.u, s.v)
        live_u = gr.to_u(c_old) > EMPTY * s.c_star
        live_v = gr.to_v(c_old) > EMPTY * s.c_star
        cpl_u = (gr.to_u(c_old), m_u, self.gamma0, k_u * vol * dt, live_u, vol, dt)
        cpl_v = (gr.to_v(c_old), m_v, self.gamma0, k_v * vol * dt, live_v, vol, dt)
        fu, fv = face_coupling(*cpl_u), face_coupling(*cpl_v)
        # faces whose solid face value is frozen at min(c_lo, c_hi) (donor cycling)
        frozen_u, frozen_v = np.zeros(live_u.shape, bool), np.zeros(live_v.shape, bool)
        fluxes = s._mass_fluxes(c_old, u_old, v_old)
        fluxes0 = self._mass_fluxes(gr, c_old, w_old, z_old)
        coll = s._collisional(c_old) if s.scene.physics.collisions else None
        visc = self._viscosity(gr, c_old)
        visc_u, visc_v = self._viscous_transpose(gr, visc)
        regularised = num.friction == "regularised"
        projection = num.friction == "projection" and (s.tan_phi > 0 or s.tan_phi_wall > 0)
        uk, vk, pk = u_old.copy(), v_old.copy(), s.p.copy()
        wk, zk, p0k = w_old.copy(), z_old.copy(), self.p0.copy()
        p_load = s._friction_pressure(pk)
        lam_u, lam_v = s._lam
        pred = fric = None
        tim["predictor"] = time.perf_counter() - t0
        for k in range(1, num.max_iterations + 1):
            t0 = time.perf_counter()
            if pred is None or regularised:
                pred = self._predict(s, fu, fv, (u_old, v_old, w_old, z_old),
                                     (uk, vk, wk, zk), fluxes, fluxes0, visc,
                                     (visc_u, visc_v), p_load, coll)
            hu, hv, hw, hz = pred  # pressure-free velocities: solid u, v; fluid u0, v0
            t1 = time.perf_counter()
            tim["predictor"] += t1 - t0
            if projection:  # (iii) Coulomb shear for the current pressures
                if fric is None:
                    from femgran.fv.solver import _chain_operator

                    fric = (_chain_operator(gr.links_u(), fu.m_eff),
                            _chain_operator(gr.links_v(), fv.m_eff))
                (us, vs, ws, zs), (lam_u, lam_v), its = self._friction(
                    s, fu, fv, pred, fric, p0k, pk, p_load, (lam_u, lam_v))
                info.friction_iterations += its
            else:
                us, vs, ws, zs = hu, hv, hw, hz
            t2 = time.perf_counter()
            tim["friction"] = tim.get("friction", 0.0) + t2 - t1
            # (v–vi) fluid and packing pressures together
            # donor cells from the last iterate
            faces_k = self._face_values(gr, c_old, uk, vk, frozen_u, frozen_v)
            p0_new, p_new, lcp_it = self._pressures(s, fu, fv, (us, vs, ws, zs), uk, vk,
                                                    faces_k, p0k, pk)
            info.lcp_iterations += lcp_it
            ru0, ru = self._response(gr.grad_u(), fu, p0_new, p_new)
            rv0, rv = self._response(gr.grad_v(), fv, p0_new, p_new)
            un, vn, wn, zn = us - ru, vs - rv, ws - ru0, zs - rv0
            tim["pressure"] = tim.get("pressure", 0.0) + time.perf_counter() - t2
            moving_u = gr.upwind_u(c_old, un) > EMPTY * s.c_star
            moving_v = gr.upwind_v(c_old, vn) > EMPTY * s.c_star
            change = max(
                float(np.abs(un - uk)[moving_u].max(initial=0.0)),
                float(np.abs(vn - vk)[moving_v].max(initial=0.0)),
                float(np.abs(wn - wk).max(initial=0.0)),
                float(np.abs(zn - zk).max(initial=0.0)),
            )
            # the donor cells the pressure problem assumed, against those of the new velocity
            faces_n = self._face_values(gr, c_old, un, vn, frozen_u, frozen_v)
            flipped, (eu, ev) = self._donor_mismatch(gr, faces_k, faces_n, (un, vn), dt)
            if flipped > MIXTURE_TOL and k >= FREE_DONOR_ITERATIONS:
                # a face whose solid velocity changes sign from iterate to iterate (it hovers
                # about zero, |u| < the velocity change) gets the face value min(c_lo, c_hi),
                # which no longer depends on the direction; the iteration then settles
                frozen_u |= eu > 0.0
                frozen_v |= ev > 0.0
                info.frozen_faces = int(frozen_u.sum() + frozen_v.sum())
            uk, vk, wk, zk, pk, p0k = un, vn, wn, zn, p_new, p0_new
            p_load = p_load + num.relax_pressure * (s._friction_pressure(pk) - p_load)
            info.iterations = k
            info.velocity_change = change
            if change < num.tol_velocity and k > 1 and flipped <= MIXTURE_TOL:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport of the solid, as the dry scheme
        t3 = time.perf_counter()
        faces = self._face_values(gr, c_old, uk, vk, frozen_u, frozen_v)
        c_new, uk, vk = s._transport(c_old, uk, vk, dt, faces)
        self.mixture_residual = self._mixture_residual(gr, c_old, faces, uk, vk, wk, zk, dt)
        if s.num.inflow == "donor":  # faces that carry nothing (after the residual)
            uk, vk = s._hold_unfed(c_new, uk, vk)
        tim["transport"] = time.perf_counter() - t3
        s.t += dt
        s.n += 1
        s._check(c_new, uk, vk, pk, fluid=(wk, zk, p0k))
        info.substeps = 1
        s.c = c_new
        s.u[1:-1, :], s.v[:, 1:-1] = uk, vk
        self.u0[1:-1, :], self.v0[:, 1:-1] = wk, zk
        s.p, self.p0 = pk, p0k
        s._lam = (lam_u, lam_v)
        if self.turbulence is not None:  # (x) k–ε with the new velocities
            t4 = time.perf_counter()
            self.turbulence.step(c_old, (s.u, s.v), (self.u0, self.v0), self.diameter,
                                 self.mu0, dt)
            for name, arr in (("k", self.turbulence.k), ("epsilon", self.turbulence.epsilon)):
                if not np.all(np.isfinite(arr)):
                    from femgran.fv.solver import SolverDiverged

                    raise SolverDiverged("non-finite value", s.t, s.n, name)
            tim["turbulence"] = time.perf_counter() - t4
        s._check_energy()
        return info

    # ------------------------------------------------------------------------------------------
    # Sub-steps
    def _drag(self, c, u, v):
        """The drag function K (2.41–2.43) at the faces, from the cell-centred slip (lagged)."""
        uc = 0.5 * (u[1:, :] + u[:-1, :])
        vc = 0.5 * (v[:, 1:] + v[:, :-1])
        w0, z0 = self.cell_velocity()
        slip = slip_speed(np.stack([w0, z0], axis=-1), np.stack([uc, vc], axis=-1))
        k = drag_function(c, 1.0 - c, slip, self.diameter, self.gamma0, self.mu0)
        return 0.5 * (k[1:, :] + k[:-1, :]), 0.5 * (k[:, 1:] + k[:, :-1])

    def _mass_fluxes(self, gr, c, w, z):
        """Fluid mass fluxes γ0 (1 − c̄) u0 through all scalar-cell faces (kg/m²/s).

        1 − c̄ (the mean of the two cells) is the fluid's face fraction of the mixture
        constraint, so that these are the fluxes its continuity uses.
        """
        gu = np.zeros((gr.nx + 1, gr.ny))
        gv = np.zeros((gr.nx, gr.ny + 1))
        gu[1:-1, :] = self.gamma0 * (1.0 - gr.to_u(c)) * w
        gv[:, 1:-1] = self.gamma0 * (1.0 - gr.to_v(c)) * z
        return gu, gv

    def _viscosity(self, gr, c):
        """Viscosity μ0 (+ μT with k–ε) at the cell centres and the cell corners (Pa s).

        Corners take the mean of their (up to four) cells; a wall corner the mean of the cells
        beside it.
        """
        mu = np.full((gr.nx, gr.ny), self.mu0)
        if self.turbulence is not None:
            mu = mu + self.turbulence.eddy_viscosity(c)
        pad = np.pad(mu, 1, mode="edge")
        return mu, 0.25 * (pad[:-1, :-1] + pad[1:, :-1] + pad[:-1, 1:] + pad[1:, 1:])

    def _viscous_transpose(self, gr, visc):
        """The lagged part ∂_j(μ ∂_i u0j) of the viscous stress per control volume (N/m).

        For a uniform μ it is μ ∂_i(∇·u0), discretely too (the differences commute); at the
        walls the tangential derivative of the zero normal velocity vanishes.
        """
        mu, mu_corner = visc
        u, v = self.u0, self.v0
        dvdx = np.zeros((gr.nx + 1, gr.ny + 1))  # ∂v0/∂x at the corners
        dvdx[1:-1, :] = (v[1:, :] - v[:-1, :]) / gr.dx
        dudy = np.zeros((gr.nx + 1, gr.ny + 1))  # ∂u0/∂y at the corners
        dudy[:, 1:-1] = (u[:, 1:] - u[:, :-1]) / gr.dy
        tx = mu * (u[1:, :] - u[:-1, :]) / gr.dx
        ty = mu * (v[:, 1:] - v[:, :-1]) / gr.dy
        cx, cy = mu_corner * dvdx, mu_corner * dudy
        vol = gr.cell_volume
        return (vol * ((tx[1:, :] - tx[:-1, :]) / gr.dx + (cx[1:-1, 1:] - cx[1:-1, :-1]) / gr.dy),
                vol * ((ty[:, 1:] - ty[:, :-1]) / gr.dy + (cy[1:, 1:-1] - cy[:-1, 1:-1]) / gr.dx))

    def _fluid_matrix(self, s, m0, old, fluxes0, source, component: str, visc=None):
        """The fluid's momentum predictor of one component (Patankar A.2, a_P = Σ a_nb + ρ°ΔV/Δt).

        Conductances μ A/Δ inside (μ of the cells and corners between the control volumes);
        at the walls tangential to the component, 2 μ A/Δ to the wall's zero velocity
        (no-slip, a half cell away) or none (free-slip); across the walls normal to it the
        neighbour is the wall's zero normal velocity.
        """
        gr = s.grid
        gu, gv = fluxes0
        mu, mu_corner = self._viscosity(gr, s.c) if visc is None else visc
        wall = 2.0 if self.no_slip else 0.0
        if component == "u":
            fe = 0.5 * (gu[1:-1, :] + gu[2:, :]) * gr.dy
            fw = 0.5 * (gu[:-2, :] + gu[1:-1, :]) * gr.dy
            fn = 0.5 * (gv[:-1, 1:] + gv[1:, 1:]) * gr.dx
            fs = 0.5 * (gv[:-1, :-1] + gv[1:, :-1]) * gr.dx
            de, dw = mu[1:, :] * gr.dy / gr.dx, mu[:-1, :] * gr.dy / gr.dx
            dn = mu_corner[1:-1, 1:] * gr.dx / gr.dy
            ds = mu_corner[1:-1, :-1] * gr.dx / gr.dy
            dn[:, -1] *= wall  # lid
            ds[:, 0] *= wall  # bed
            gravity = s.gx
        else:
            fn = 0.5 * (gv[:, 1:-1] + gv[:, 2:]) * gr.dx
            fs = 0.5 * (gv[:, :-2] + gv[:, 1:-1]) * gr.dx
            fe = 0.5 * (gu[1:, :-1] + gu[1:, 1:]) * gr.dy
            fw = 0.5 * (gu[:-1, :-1] + gu[:-1, 1:]) * gr.dy
            dn, ds = mu[:, 1:] * gr.dx / gr.dy, mu[:, :-1] * gr.dx / gr.dy
            de = mu_corner[1:, 1:-1] * gr.dy / gr.dx
            dw = mu_corner[:-1, 1:-1] * gr.dy / gr.dx
            de[-1, :] *= wall  # side walls
            dw[0, :] *= wall
            gravity = s.gy
        ae, aw = s._hybrid(fe, de)[0], s._hybrid(fw, dw)[1]
        an, as_ = s._hybrid(fn, dn)[0], s._hybrid(fs, ds)[1]
        b = m0 / s._h * old + m0 * gravity + source
        links = gr.links_u() if component == "u" else gr.links_v()
        return s._assemble(m0, ae, aw, an, as_, b, links, None)

    def _predict(self, s, fu, fv, old, current, fluxes, fluxes0, visc, transpose, p_load, coll):
        """(ii–iii) Both phases' predictors, coupled by the implicit drag, per component.

        The last step's pressures are in them (buoyancy −c ∇p0 on both phases, −∇p on the
        solid), so that a mixture at rest stays exactly at rest (the viscous and convective
        operators then act on zero); the returned velocities are the pressure-free ones, the
        per-face response to those pressures added back, so that the pressure problem solves
        for the full p0 and p (an incremental projection).
        """
        gr = s.grid
        u_old, v_old, w_old, z_old = old
        uk, vk, wk, zk = current
        Au, bu, aPu = s._predictor_u(fu.m, u_old, uk, fluxes, p_load, coll)
        Av, bv, aPv = s._predictor_v(fv.m, v_old, vk, fluxes, p_load, coll)
        gp0u = (gr.grad_u() @ self.p0.ravel()).reshape(uk.shape)
        gp0v = (gr.grad_v() @ self.p0.ravel()).reshape(vk.shape)
        gpu = (gr.grad_u() @ s.p.ravel()).reshape(uk.shape)
        gpv = (gr.grad_v() @ s.p.ravel()).reshape(vk.shape)
        vol = gr.cell_volume
        A0u, b0u, aP0u = self._fluid_matrix(s, fu.m0, w_old, fluxes0,
                                            transpose[0] - vol * (1.0 - fu.c) * gp0u, "u", visc)
        A0v, b0v, aP0v = self._fluid_matrix(s, fv.m0, z_old, fluxes0,
                                            transpose[1] - vol * (1.0 - fv.c) * gp0v, "v", visc)
        bu = bu - vol * (fu.c * gp0u + gpu)
        bv = bv - vol * (fv.c * gp0v + gpv)
        alpha = s.num.relax_velocity
        if alpha < 1.0 and s.num.friction == "regularised":  # as _assemble relaxed a_P
            bu = bu + (1.0 - alpha) / alpha * aPu * uk
            bv = bv + (1.0 - alpha) / alpha * aPv * vk
            b0u = b0u + (1.0 - alpha) / alpha * aP0u * wk
            b0v = b0v + (1.0 - alpha) / alpha * aP0v * zk
        w, u = _solve_coupled(A0u, Au, fu.kappa / s._h, b0u, bu, wk, uk)
        z, v = _solve_coupled(A0v, Av, fv.kappa / s._h, b0v, bv, zk, vk)
        u, v = np.where(fu.free, u, 0.0), np.where(fv.free, v, 0.0)
        return (u + fu.a1 * gp0u + fu.b1 * gpu, v + fv.a1 * gp0v + fv.b1 * gpv,
                w + fu.a0 * gp0u + fu.b0 * gpu, z + fv.a0 * gp0v + fv.b0 * gpv)

    def _friction(self, s, fu, fv, pred, fric, p0k, pk, p_load, lam):
        """(iii) Coulomb friction on the solid velocity for the current pressures.

        The dry scheme's projection with the effective masses of ``fric``; the fluid follows
        by κ/(m0 + κ) of the solid's change. Returns the four velocities with the friction
        impulses (pressure responses added back), the impulses and the iterations used.
        """
        gr = s.grid
        hu, hv, hw, hz = pred
        ru0, ru = self._response(gr.grad_u(), fu, p0k, pk)
        rv0, rv = self._response(gr.grad_v(), fv, p0k, pk)
        su, lam_u, it_u = s._project_friction(hu - ru, fric[0], gr.links_u(), p_load, lam[0])
        sv, lam_v, it_v = s._project_friction(hv - rv, fric[1], gr.links_v(), p_load, lam[1])
        su, sv = np.where(fu.free, su, 0.0), np.where(fv.free, sv, 0.0)
        ws = hw + fu.follow * (su + ru - hu)  # the fluid dragged along
        zs = hz + fv.follow * (sv + rv - hv)
        return (su + ru, sv + rv, ws, zs), (lam_u, lam_v), it_u + it_v

    @staticmethod
    def _response(grad, f: FaceCoupling, p0, p):
        """Velocity response (fluid, solid) of one component to the pressures (m/s)."""
        g0 = (grad @ p0.ravel()).reshape(f.c.shape)
        g1 = (grad @ p.ravel()).reshape(f.c.shape)
        return f.a0 * g0 + f.b0 * g1, f.a1 * g0 + f.b1 * g1

    def _pressures(self, s, fu, fv, hat, uk, vk, faces_c, p0k, pk):
        """(v–vi) Fluid and packing pressures as one complementarity problem.

        Rows of the fluid (every cell but the reference one, p0 free):
            Σ_f A [(1 − c̄)(û0 − a0 ∇p0 − b0 ∇p) + ĉ (û − a1 ∇p0 − b1 ∇p)]_f = 0,
        rows of the solid where a flux can reach (p >= 0, the dry scheme's donor weights ω):
            p >= 0 ⊥ (c* − c)ΔV/(c*Δt) + Σ_f A ω_f (û − a1 ∇p0 − b1 ∇p)_f >= 0.
        The matrix is not symmetric; the semismooth Newton (primal–dual active set) method
        of :func:`~femgran.fv.lcp.solve_box_qp` solves it with infinite bounds on p0.
        """
        from femgran.fv.solver import (
            PACKED,
            PACKING_TOL,
            SubSolveFailed,
            _side_weights,
        )

        gr = s.grid
        hu, hv, hw, hz = hat
        c, cs = s.c, s.c_star
        packed = (c >= PACKED * cs).astype(float)
        inflow = s.num.inflow
        wu_lo, wu_hi = _side_weights(c[:-1, :], c[1:, :], packed[:-1, :], packed[1:, :], uk, cs,
                                     inflow)
        wv_lo, wv_hi = _side_weights(c[:, :-1], c[:, 1:], packed[:, :-1], packed[:, 1:], vk, cs,
                                     inflow)
        cu, cv = faces_c
        Du, Dv = gr.div_u(), gr.div_v()
        (Du_lo, Du_hi), (Dv_lo, Dv_hi) = gr.div_u_sides(), gr.div_v_sides()
        # (block row, block column, weight seen by the low cell, by the high cell) per
        # component: the mixture rows weigh the fluid response by 1 − c̄ and the solid's by ĉ
        ou, ov = 1.0 - fu.c, 1.0 - fv.c  # the fluid's face fractions, 1 − c̄
        mix_u0, mix_v0 = ou * fu.a0 + cu * fu.a1, ov * fv.a0 + cv * fv.a1
        mix_u1, mix_v1 = ou * fu.b0 + cu * fu.b1, ov * fv.b0 + cv * fv.b1
        blocks = {
            "u": [(0, 0, mix_u0, mix_u0), (0, 1, mix_u1, mix_u1),
                  (1, 0, wu_lo * fu.a1, wu_hi * fu.a1), (1, 1, wu_lo * fu.b1, wu_hi * fu.b1)],
            "v": [(0, 0, mix_v0, mix_v0), (0, 1, mix_v1, mix_v1),
                  (1, 0, wv_lo * fv.a1, wv_hi * fv.a1), (1, 1, wv_lo * fv.b1, wv_hi * fv.b1)],
        }
        q0 = Du @ (ou * hw + cu * hu).ravel() + Dv @ (ov * hz + cv * hv).ravel()
        r = (cs - c) / (cs * s._h) * gr.cell_volume
        q1 = (r.ravel() + Du_lo @ (wu_lo * hu).ravel() + Du_hi @ (wu_hi * hu).ravel()
              + Dv_lo @ (wv_lo * hv).ravel() + Dv_hi @ (wv_hi * hv).ravel())
        n = gr.n_cells
        faces = self._faces(gr)
        diag = np.zeros(n)  # of the packing block: cells that a flux can reach
        for comp in ("u", "v"):
            lo, hi, coef = faces[comp]
            _, _, w_lo, w_hi = blocks[comp][3]
            diag += (np.bincount(lo, coef * w_lo.ravel(), n)
                     + np.bincount(hi, coef * w_hi.ravel(), n))
        solid_rows = np.nonzero(diag > 1e-12 * diag.max(initial=0.0))[0]
        fluid_rows = np.delete(np.arange(n), self.ref)
        rows = np.concatenate([fluid_rows, n + solid_rows])
        M = _assemble_blocks(faces, blocks, n, rows)
        nf = fluid_rows.size
        pinned = _islands(M[nf:, nf:], solid_rows, packed.ravel()[solid_rows] > 0, gr.ny)
        if pinned.size:  # their packing pressure is zero: rows dropped
            solid_rows = np.setdiff1d(solid_rows, pinned)
            rows = np.concatenate([fluid_rows, n + solid_rows])
            M = _assemble_blocks(faces, blocks, n, rows)
        q = np.concatenate([q0, q1])[rows]
        lower = np.concatenate([np.full(nf, -np.inf), np.zeros(solid_rows.size)])
        x0 = np.concatenate([p0k.ravel()[fluid_rows], pk.ravel()[solid_rows]])
        res = solve_box_qp(M, q, lower, np.full(rows.size, np.inf), x0=x0,
                           grad_tol=PACKING_TOL * gr.cell_volume / s._h, cache=self._lcp_cache,
                           permc_spec="MMD_AT_PLUS_A")
        if not res.converged:
            raise SubSolveFailed(
                f"fluid and packing pressures did not converge (KKT error {res.kkt_error:.2e})",
                s.t, s.n, "p0")
        p0 = np.zeros(n)
        p = np.zeros(n)
        p0[fluid_rows] = res.x[:nf]
        p[solid_rows] = res.x[nf:]
        return p0.reshape(c.shape), p.reshape(c.shape), res.iterations

    def _faces(self, gr):
        """Per component: the low and high cells of every interior face and A/Δ (cached)."""
        if getattr(self, "_face_cells", None) is None:
            i, j = np.meshgrid(np.arange(1, gr.nx), np.arange(gr.ny), indexing="ij")
            u = ((i - 1) * gr.ny + j).ravel(), (i * gr.ny + j).ravel(), gr.dy / gr.dx
            i, j = np.meshgrid(np.arange(gr.nx), np.arange(1, gr.ny), indexing="ij")
            v = (i * gr.ny + j - 1).ravel(), (i * gr.ny + j).ravel(), gr.dx / gr.dy
            self._face_cells = {"u": u, "v": v}
        return self._face_cells

    @staticmethod
    def _face_values(gr, c, u, v, frozen_u, frozen_v):
        """The solid's face values ĉ of the transport: donor cells, min(c_lo, c_hi) if frozen."""
        cu = np.where(frozen_u, np.minimum(c[:-1, :], c[1:, :]), gr.upwind_u(c, u))
        cv = np.where(frozen_v, np.minimum(c[:, :-1], c[:, 1:]), gr.upwind_v(c, v))
        return cu, cv

    @staticmethod
    def _mixture_residual(gr, c_old, faces, u, v, w, z, dt) -> float:
        """Largest |Σ_f A [(1 − c̄) u0 + ĉ u]_f| Δt/ΔV, ĉ the transport's face value."""
        cu, cv = faces
        ou, ov = 1.0 - gr.to_u(c_old), 1.0 - gr.to_v(c_old)
        div = gr.divergence(ou * w + cu * u, ov * z + cv * v)
        return float(np.abs(div).max() * dt / gr.cell_volume)

    @staticmethod
    def _donor_mismatch(gr, assumed, new_faces, new, dt):
        """Volume error Δt/ΔV of the mixture rows from the face values of the new velocity.

        The pressure problem assumed the face values ``assumed``. Returns the largest error of
        a cell and every face's share of it (fractions of a cell's volume per step).
        """
        un, vn = new
        du = (new_faces[0] - assumed[0]) * un
        dv = (new_faces[1] - assumed[1]) * vn
        cell = float(np.abs(gr.divergence(du, dv)).max() * dt / gr.cell_volume)
        return cell, (np.abs(du) * dt / gr.dx, np.abs(dv) * dt / gr.dy)


#: Steps from the initial state whose pressures (not motion) start the run.
INITIAL_PRESSURE_STEPS = 2
#: Iterations of a step in which the solid's donor cells may change freely; from then on a
#: face whose donor changes again gets the face value min(c_lo, c_hi) for the rest of the step.
FREE_DONOR_ITERATIONS = 2
#: Largest change of a cell's mixture volume per step (fraction of the cell) that a change of
#: the solid's donor cells between the last two iterations may cause before one more iteration
#: is taken: 1 % of the pressure problem's tolerance (``PACKING_TOL``), so that the mixture
#: constraint holds after the transport as well as the pressure problem solves it.
MIXTURE_TOL = 1.0e-12


def _assemble_blocks(faces, blocks, n, rows):
    """The 2 × 2 block matrix of pressure → volume rate, restricted to ``rows`` (CSR).

    A face of weights (ω_lo, ω_hi) adds −Σ_sides D diag(ω) G: A/Δ ω_lo (p_lo − p_hi) to the row
    of its low cell and A/Δ ω_hi (p_hi − p_lo) to the row of its high cell, in the block
    (row block, column block) of the entry.
    """
    r_all, c_all, v_all = [], [], []
    for comp, entries in blocks.items():
        lo, hi, coef = faces[comp]
        for bi, bj, w_lo, w_hi in entries:
            a_lo, a_hi = coef * w_lo.ravel(), coef * w_hi.ravel()
            ri, cj = bi * n, bj * n
            r_all += [ri + lo, ri + lo, ri + hi, ri + hi]
            c_all += [cj + lo, cj + hi, cj + hi, cj + lo]
            v_all += [a_lo, -a_lo, a_hi, -a_hi]
    pos = np.full(2 * n, -1)
    pos[rows] = np.arange(rows.size)
    r, c, v = pos[np.concatenate(r_all)], pos[np.concatenate(c_all)], np.concatenate(v_all)
    keep = (r >= 0) & (c >= 0)
    return sp.csr_matrix((v[keep], (r[keep], c[keep])), shape=(rows.size, rows.size))


def _islands(block, cells, packed, ny):
    """Cells that fix the packing pressure of packed groups no flux leaves (one per group).

    Where every face around a group of packing rows is a wall or holds its solid velocity at
    zero, a constant added to the group's pressure changes no velocity: if the group is all
    packed (every row an equation, none at p = 0) the rows are singular. Such a group is
    enclosed and at rest; its pressure is fixed to zero in its topmost cell.
    """
    if cells.size == 0:
        return cells
    from scipy.sparse.csgraph import connected_components

    block = sp.csr_matrix(block)
    leak = np.asarray(block.sum(axis=1)).ravel()
    scale = block.diagonal()
    count, label = connected_components(block, directed=False)
    closed = np.ones(count, bool)
    np.logical_and.at(closed, label, (leak <= 1e-12 * np.maximum(scale, 1e-300)) & packed)
    if not closed.any():
        return cells[:0]
    height = cells % ny
    out = []
    for group in np.nonzero(closed)[0]:
        members = np.nonzero(label == group)[0]
        out.append(cells[members[np.argmax(height[members])]])
    return np.array(out, dtype=cells.dtype)


def _solve_coupled(A0, A1, k_dt, b0, b1, x0, x1):
    """Solve [[A0 + diag(KΔV), −diag(KΔV)], [−diag(KΔV), A1 + diag(KΔV)]] (x0, x1) = (b0, b1).

    BiCGSTAB preconditioned by the exact inverse of the 2×2 diagonal block of every face (the
    stiff drag couples a face's two velocities, not its neighbours); a direct solve is the
    fallback.
    """
    shape0, shape1 = x0.shape, x1.shape
    k = k_dt.ravel()
    n = k.size
    coupling = sp.diags(k)
    A = sp.bmat([[A0 + coupling, -coupling], [-coupling, A1 + coupling]], format="csr")
    d = A.diagonal()
    d0, d1 = d[:n], d[n:]
    det = d0 * d1 - k * k
    idx = np.arange(n)
    P = sp.csr_matrix(
        (np.concatenate([d1 / det, d0 / det, k / det, k / det]),
         (np.concatenate([idx, idx + n, idx, idx + n]),
          np.concatenate([idx, idx + n, idx + n, idx]))),
        shape=(2 * n, 2 * n))
    b = np.concatenate([b0.ravel(), b1.ravel()])
    guess = np.concatenate([x0.ravel(), x1.ravel()])
    x, converged = _bicgstab(A, b, guess, P, rtol=1e-12, maxiter=2000)
    if not converged or not np.all(np.isfinite(x)):
        x = spla.spsolve(A.tocsc(), b)
    return x[:n].reshape(shape0), x[n:].reshape(shape1)


def _dot(a, b) -> float:
    # not BLAS: a multithreaded BLAS dot of 10^4–10^5 entries costs milliseconds on a loaded
    # machine (threads waiting for cores), 1000 times the arithmetic
    return float(np.einsum("i,i->", a, b))


def _bicgstab(A, b, x, M, rtol: float, maxiter: int):
    """Right-preconditioned BiCGSTAB (van der Vorst 1992), stopping at ‖b − Ax‖ <= rtol ‖b‖.

    Returns the solution and whether it converged.
    """
    target = rtol * math.sqrt(_dot(b, b))
    r = b - A @ x
    if math.sqrt(_dot(r, r)) <= target:
        return x, True
    rhat = r.copy()
    rho = alpha = omega = 1.0
    v = np.zeros_like(b)
    p = np.zeros_like(b)
    for _ in range(maxiter):
        rho_new = _dot(rhat, r)
        if rho_new == 0.0 or omega == 0.0:
            return x, False
        p = r + (rho_new / rho) * (alpha / omega) * (p - omega * v)
        ph = M @ p
        v = A @ ph
        alpha = rho_new / _dot(rhat, v)
        s = r - alpha * v
        if math.sqrt(_dot(s, s)) <= target:
            return x + alpha * ph, True
        sh = M @ s
        t = A @ sh
        omega = _dot(t, s) / _dot(t, t)
        x = x + alpha * ph + omega * sh
        r = s - omega * t
        if math.sqrt(_dot(r, r)) <= target:
            return x, True
        rho = rho_new
    return x, False
