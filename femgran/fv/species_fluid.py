"""A moving ambient fluid with N solid species in the FV reference (thesis 2.47–2.49, 2.39–2.46).

The fluid (α = 0) and every solid species β = 1..N, c0 = 1 − Σβ cβ:

    fluid (2.48):  ∂(ρ0 u0)/∂t + ∇·(ρ0 u0 u0) = ρ0 g − c0 ∇p0 + ∇·τ0 − Σβ Kβ (u0 − uβ),
    solid (2.49):  ∂(ρβ uβ)/∂t + ∇·(ρβ uβ uβ) = ρβ g − cβ ∇p0 + Kβ (u0 − uβ)
                                                − c0 ∇pβ − cβ ∇P + Coulomb,   P = Σα pα,

the solid pressures entering as in :mod:`femgran.fv.species` (the normal part of 2.38), the
fluid's buoyancy −cβ ∇p0 on every species (2.39), and the drag Kβ of eqs. 2.41–2.43 with each
species' own diameter dβ, fraction cβ and slip |u0 − uβ| (``closures.drag.drag_function`` is
linear in cβ, so identical species share the drag in proportion to their fractions). The step
is that of :mod:`femgran.fv.fluid` with its 2×2 per-face coupling made (N+1)×(N+1):

(i)    Kβ from the last step's slip of every species (lagged; the drag itself implicit);
(ii–iii) the momentum predictors of the fluid and all species as one system per velocity
       component, the arrow-shaped per-face drag block [[A0 + Σ κβ/Δt, −κβ/Δt], [−κβ/Δt,
       Aβ + κβ/Δt]] (κβ = Kβ ΔV Δt), solved by BiCGSTAB preconditioned with the exact inverse of
       each face's (N+1)×(N+1) diagonal block;
(iii)  Coulomb friction of all species — their own shear (2.49) and the interaction part of
       2.38 (tan φβα, on relative shear; :mod:`femgran.fv.interspecies`) — as one
       box-constrained QP on their link impulses, the impulse on species β moving every
       constituent at the face by the per-face inverse mass M⁻¹ = [diag(m0, m1..mN) +
       κ arrow]⁻¹ (one species: the m + m0 κ/(m0 + κ) effective mass of
       :mod:`femgran.fv.fluid`);
       The friction loads follow the pressures for :data:`FREE_LOAD_ITERATIONS` iterations
       of a step and then stay (the bound of a lagged Coulomb stress, see there);
(v–vi) the fluid pressure and all packing pressures as one complementarity problem: p0 free
       with the mixture constraint Σ_f A [(1 − c̄) u0 + Σβ ĉβ uβ]_f = 0 (ĉβ the donor face value
       of species β's transport, c̄ = Σβ c̄β the face mean, so c0 := 1 − Σβ cβ obeys the
       fluid's continuity), and every species' packing row of :mod:`femgran.fv.species`
       (pβ >= 0 ⊥ Xβ δβ ΔV/(cΔt) + Σ_f A ωβ,f uβ,f >= 0). The velocities respond to all
       pressures through the per-face response R = ΔV Δt M⁻¹ B, B the (N+1)×(N+1) map from
       the pressure gradients to the forces above (SIMPLEC: exact for a uniform correction);
(viii) donor-cell transport of every species (frozen face values where a donor cycles);
(x)    with k–ε, k and ε with the drag work summed over species, Σβ Kβ |u0 − uβ|² (2.45–2.46).

Split invariance (thesis §5.2.1) holds by construction: for identical species of shares Xβ
every per-face matrix maps the shared forces Xβ F to the monodisperse velocity, so pβ = Xβ P and
λβ = Xβ λ with the monodisperse P and friction impulses λ solve all three sub-problems.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femgran.closures.drag import drag_function, slip_speed
from femgran.fv.fluid import (
    FREE_DONOR_ITERATIONS,
    INITIAL_PRESSURE_STEPS,
    MIXTURE_TOL,
    FluidPhase,
    _bicgstab,
    _islands,
)
from femgran.fv.lcp import physical_kkt, solve_box_qp

__all__ = ["MixtureFluid", "FREE_LOAD_ITERATIONS"]

#: Iterations of a step in which the species' friction loads follow their pressures; from then
#: on the loads stay as they are for the rest of the step. Where fine grains are locked to the
#: fluid by their drag (0.2 mm in water), the constraints of the fluid and of the fines in a
#: packed bed are nearly the same and their pressures' split is ill-determined; friction bounds
#: that follow that split made the iteration diverge (A2.4 at 2.5 cm: 17 of 40 steps without
#: convergence in 50 iterations, velocity changes growing to 3 cm/s; none with the loads fixed).
#: Split species (and the monodisperse fluid scheme) converge in 2–5 iterations, untouched.
FREE_LOAD_ITERATIONS = 6


class MixtureFluid(FluidPhase):
    """The ambient fluid coupled to the N species of an :class:`~femgran.fv.species.FVMixture`.

    Attributes: as :class:`~femgran.fv.fluid.FluidPhase` (u0, v0, p0, mixture_residual,
    turbulence); ``diameters`` the N grain diameters (m).
    """

    def __init__(self, solver):
        scene = solver.scene
        gr = solver.grid
        self.gamma0 = scene.fluid.density
        self.mu0 = scene.fluid.viscosity
        self.diameters = list(solver._diameters)
        self.diameter = None  # one per species: self.diameters
        self.no_slip = scene.boundary.fluid_wall == "no-slip"
        self.u0 = np.zeros((gr.nx + 1, gr.ny))
        self.v0 = np.zeros((gr.nx, gr.ny + 1))
        self.ref = gr.ny - 1
        gx, gy = solver.fluid_gravity
        xc, yc = gr.cell_centres()
        self.p0 = self.gamma0 * (gx * (xc - xc[0, -1]) + gy * (yc - yc[0, -1]))
        self.mixture_residual = 0.0
        self._lcp_cache: dict = {}
        self._fric_cache: dict = {}
        self._initialised = False
        self.turbulence = None
        if scene.physics.fluid == "k-epsilon":
            from femgran.fv.turbulence import KEpsilon

            self.turbulence = KEpsilon(gr, self.gamma0, self.mu0)

    # ------------------------------------------------------------------------------------------
    def _initialise_pressures(self, s, dt: float) -> None:
        """Pressures consistent with the initial state (as :class:`FluidPhase`), N species."""
        def snapshot():
            return (s.cs, s.us.copy(), s.vs.copy(), list(s._lams), s.t, s.n)

        state, fluid = snapshot(), self._save()
        for _ in range(INITIAL_PRESSURE_STEPS):
            self._step(s, dt)
            ps, p0 = s.ps, self.p0
            s.cs, s.us, s.vs, s._lams, s.t, s.n = (state[0], state[1].copy(), state[2].copy(),
                                                   list(state[3]), state[4], state[5])
            self._restore(fluid)
            s.ps, self.p0 = ps, p0
            s._sync()
            state, fluid = snapshot(), self._save()
        self._initialised = True

    def _drag_species(self, cs, c, us, vs):
        """Kβ (2.41–2.43) of every species at the faces from its cell-centred slip (lagged)."""
        w0, z0 = self.cell_velocity()
        fluid = np.stack([w0, z0], axis=-1)
        k_u, k_v = [], []
        for a, d in enumerate(self.diameters):
            uc = 0.5 * (us[a, 1:, :] + us[a, :-1, :])
            vc = 0.5 * (vs[a, :, 1:] + vs[a, :, :-1])
            slip = slip_speed(fluid, np.stack([uc, vc], axis=-1))
            k = drag_function(cs[a], 1.0 - c, slip, d, self.gamma0, self.mu0)
            k_u.append(0.5 * (k[1:, :] + k[:-1, :]))
            k_v.append(0.5 * (k[:, 1:] + k[:, :-1]))
        return np.array(k_u), np.array(k_v)

    def _step(self, s, dt: float):
        from femgran.fv.solver import EMPTY, MASS_FLOOR, StepInfo
        from femgran.fv.species import FLOOR_SHARE, carried

        gr, num = s.grid, s.num
        s._h = dt
        info = StepInfo()
        tim = info.timings
        t0 = time.perf_counter()
        n = len(s.species)
        cref = s.c_star
        cs_old = s.cs
        c_old = cs_old.sum(0)
        vol = gr.cell_volume
        cu = np.array([gr.to_u(c) for c in cs_old])
        cv = np.array([gr.to_v(c) for c in cs_old])
        tot_u, tot_v = cu.sum(0), cv.sum(0)
        share_u = cu / np.where(tot_u > 0, tot_u, 1.0)
        share_v = cv / np.where(tot_v > 0, tot_v, 1.0)
        m_u, m_v, fluxes = [], [], []
        for a, p in enumerate(s._params):
            floor = MASS_FLOOR * p["gamma"] * cref
            m_u.append(np.maximum(p["gamma"] * cu[a], floor * np.maximum(share_u[a], FLOOR_SHARE))
                       * vol)
            m_v.append(np.maximum(p["gamma"] * cv[a], floor * np.maximum(share_v[a], FLOOR_SHARE))
                       * vol)
            with s._species(a, cs_old[a]):
                fluxes.append(s._mass_fluxes(cs_old[a], s.us[a, 1:-1, :], s.vs[a, :, 1:-1]))
        live_u, live_v = carried(cu, tot_u, cref), carried(cv, tot_v, cref)
        k_u, k_v = self._drag_species(cs_old, c_old, s.us, s.vs)
        fu = _Coupling(cu, np.array(m_u), self.gamma0, k_u * vol * dt, live_u, vol, dt)
        fv = _Coupling(cv, np.array(m_v), self.gamma0, k_v * vol * dt, live_v, vol, dt)
        u_old = [s.us[a, 1:-1, :].copy() for a in range(n)]
        v_old = [s.vs[a, :, 1:-1].copy() for a in range(n)]
        w_old, z_old = self.u0[1:-1, :].copy(), self.v0[:, 1:-1].copy()
        fluxes0 = self._mass_fluxes(gr, c_old, w_old, z_old)
        visc = self._viscosity(gr, c_old)
        visc_u, visc_v = self._viscous_transpose(gr, visc)
        projection = num.friction == "projection" and any(
            p["tan_phi"] > 0 or p["tan_phi_wall"] > 0 for p in s._params)
        frozen_u = np.zeros(live_u.shape, bool)
        frozen_v = np.zeros(live_v.shape, bool)
        uk, vk = [u.copy() for u in u_old], [v.copy() for v in v_old]
        wk, zk = w_old.copy(), z_old.copy()
        pk, p0k = s.ps.copy(), self.p0.copy()
        p_load = []
        for a in range(n):
            with s._species(a, cs_old[a]):
                p_load.append(s._friction_pressure(pk[a]))
        p_pair = pk.copy()  # the packing pressures of the interaction bounds (2.38)
        lams = list(s._lams)
        lam_joint = getattr(self, "_lam_joint", (None, None))
        pred = self._predict_all(s, fu, fv, (u_old, v_old, w_old, z_old), fluxes, fluxes0, visc,
                                 (visc_u, visc_v), p_load)
        tim["predictor"] = time.perf_counter() - t0
        for k in range(1, num.max_iterations + 1):
            t1 = time.perf_counter()
            hat = pred  # pressure-free velocities: species u, v (n, ...), fluid u0, v0
            if projection:
                hat, lam_joint, its = self._friction_all(s, fu, fv, pred, p0k, pk, p_load,
                                                         p_pair, cs_old, lam_joint)
                info.friction_iterations += its
            t2 = time.perf_counter()
            tim["friction"] = tim.get("friction", 0.0) + t2 - t1
            faces_k = self._species_faces(gr, cs_old, uk, vk, frozen_u, frozen_v)
            p0_new, p_new, lcp_it = self._pressures_all(s, fu, fv, hat, uk, vk, faces_k, p0k, pk,
                                                        cu, cv)
            info.lcp_iterations += lcp_it
            un, vn, wn, zn = _corrected(gr, fu, fv, hat, p0_new, p_new)
            tim["pressure"] = tim.get("pressure", 0.0) + time.perf_counter() - t2
            change = max(float(np.abs(wn - wk).max(initial=0.0)),
                         float(np.abs(zn - zk).max(initial=0.0)))
            for a in range(n):
                moving_u = gr.upwind_u(cs_old[a], un[a]) > EMPTY * cref
                moving_v = gr.upwind_v(cs_old[a], vn[a]) > EMPTY * cref
                change = max(change, float(np.abs(un[a] - uk[a])[moving_u].max(initial=0.0)),
                             float(np.abs(vn[a] - vk[a])[moving_v].max(initial=0.0)))
            faces_n = self._species_faces(gr, cs_old, un, vn, frozen_u, frozen_v)
            flipped, eu, ev = _species_mismatch(gr, faces_k, faces_n, un, vn, dt)
            if flipped > MIXTURE_TOL and k >= FREE_DONOR_ITERATIONS:
                frozen_u |= eu > 0.0
                frozen_v |= ev > 0.0
                info.frozen_faces = int(frozen_u.sum() + frozen_v.sum())
            uk, vk, wk, zk, pk, p0k = un, vn, wn, zn, p_new, p0_new
            if k < FREE_LOAD_ITERATIONS:
                p_pair = p_pair + num.relax_pressure * (pk - p_pair)
                for a in range(n):
                    with s._species(a, cs_old[a]):
                        p_load[a] = p_load[a] + num.relax_pressure * (
                            s._friction_pressure(pk[a]) - p_load[a])
            info.iterations = k
            info.velocity_change = change
            if change < num.tol_velocity and k > 1 and flipped <= MIXTURE_TOL:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport of every species with its own corrected velocities
        t3 = time.perf_counter()
        from femgran.fv.solver import COURANT_TRACE, _CourantExceeded, _outflow_courant

        faces = self._species_faces(gr, cs_old, uk, vk, frozen_u, frozen_v)
        cs_new = np.empty_like(cs_old)
        for a in range(n):
            uk[a] = np.where(live_u[a], uk[a], 0.0)
            vk[a] = np.where(live_v[a], vk[a], 0.0)
            courant = np.where(cs_old[a] > COURANT_TRACE * s.c_star,
                               _outflow_courant(gr, uk[a], vk[a], dt), 0.0)
            if courant.max() > 1.0 + 1e-9:
                at = np.unravel_index(np.argmax(courant), courant.shape)
                raise _CourantExceeded(float(courant.max()), at,
                                       f"c[{s.species_names()[a]}]")
            cs_new[a] = cs_old[a] - dt / vol * gr.divergence(uk[a] * faces[0][a],
                                                             vk[a] * faces[1][a])
        ou, ov = 1.0 - tot_u, 1.0 - tot_v
        div = gr.divergence(ou * wk + sum(faces[0][a] * uk[a] for a in range(n)),
                            ov * zk + sum(faces[1][a] * vk[a] for a in range(n)))
        self.mixture_residual = float(np.abs(div).max() * dt / vol)
        tim["transport"] = time.perf_counter() - t3
        s.t += dt
        s.n += 1
        s._check_species(cs_new, uk, vk, pk)
        for name, arr in (("u0", wk), ("v0", zk), ("p0", p0k)):
            if not np.all(np.isfinite(arr)):
                from femgran.fv.solver import SolverDiverged, _where

                bad = np.argwhere(~np.isfinite(arr))[0]
                raise SolverDiverged("non-finite value", s.t, s.n, name, _where(gr, bad))
        info.substeps = 1
        s.cs = cs_new
        for a in range(n):
            s.us[a, 1:-1, :], s.vs[a, :, 1:-1] = uk[a], vk[a]
        self.u0[1:-1, :], self.v0[:, 1:-1] = wk, zk
        s.ps, self.p0 = pk, p0k
        s._lams = lams
        self._lam_joint = lam_joint
        s._sync()
        if self.turbulence is not None:  # (x) k–ε with the new velocities
            t4 = time.perf_counter()
            self.turbulence.step_species(cs_old, (s.us, s.vs), (self.u0, self.v0),
                                         self.diameters, self.mu0, dt)
            for name, arr in (("k", self.turbulence.k), ("epsilon", self.turbulence.epsilon)):
                if not np.all(np.isfinite(arr)):
                    from femgran.fv.solver import SolverDiverged

                    raise SolverDiverged("non-finite value", s.t, s.n, name)
            tim["turbulence"] = time.perf_counter() - t4
        s._check_energy()
        return info

    # ------------------------------------------------------------------------------------------
    def _predict_all(self, s, fu, fv, old, fluxes, fluxes0, visc, transpose, p_load):
        """(ii–iii) The predictors of the fluid and all species, coupled by the implicit drag.

        As :meth:`FluidPhase._predict`: the last step's pressures are in the right-hand sides
        and their per-face response is added back, so the returned velocities are the
        pressure-free ones (incremental projection).
        """
        gr = s.grid
        n = len(s.species)
        u_old, v_old, w_old, z_old = old
        vol = gr.cell_volume
        out = {}
        for comp, f, grad, olds, old0, tr in (
            ("u", fu, gr.grad_u(), u_old, w_old, transpose[0]),
            ("v", fv, gr.grad_v(), v_old, z_old, transpose[1]),
        ):
            shape = old0.shape
            g0 = (grad @ self.p0.ravel()).reshape(shape)
            gs = [(grad @ p.ravel()).reshape(shape) for p in s.ps]
            gP = sum(gs)
            mats, rhs = [], []
            with s._species(0, s.cs[0]):  # the fluid's gravity is the species' (no buoyancy)
                A0, b0, _ = self._fluid_matrix(s, f.m0.reshape(shape), old0, fluxes0,
                                               tr - vol * (1.0 - f.c) * g0, comp, visc)
            mats.append(A0)
            rhs.append(b0)
            for a in range(n):
                with s._species(a, s.cs[a]):
                    pred = s._predictor_u if comp == "u" else s._predictor_v
                    A, b, _ = pred(f.m[a].reshape(shape), olds[a], olds[a], fluxes[a],
                                   p_load[a], None)
                mats.append(A)
                rhs.append(b - vol * (f.ca[a] * g0 + f.c0 * gs[a] + f.ca[a] * gP))
            x = _solve_arrow(mats, f.kappa.reshape(n, -1) / s._h, rhs,
                             [old0] + list(olds))
            grads = [g0] + gs
            vel = [xi.reshape(shape) for xi in x]
            back = f.respond(grads)  # R g of the last step's pressures, per constituent
            vel = [np.where(f.free[a - 1], vel[a], 0.0) if a > 0 else vel[a]
                   for a in range(n + 1)]
            out[comp] = [vel[k] + back[k] for k in range(n + 1)]
        return ([out["u"][a + 1] for a in range(n)], [out["v"][a + 1] for a in range(n)],
                out["u"][0], out["v"][0])

    def _friction_all(self, s, fu, fv, pred, p0k, pk, p_load, p_pair, cs_old, lam0):
        """(iii) Coulomb friction of all species for the current pressures, one joint QP.

        The species' own shear and the interaction part of 2.38
        (:mod:`femgran.fv.interspecies`); an impulse on species β's dofs changes the velocity of
        every constituent k at a face by M⁻¹[k, β] (the fluid and the other species follow
        through the drag). Returns the velocities with the friction impulses (pressure
        responses added back), the impulses and the QP iterations.
        """
        from femgran.fv.interspecies import joint_friction, pair_bounds
        from femgran.fv.solver import FRICTION_TOL, SubSolveFailed, friction_iterations

        gr = s.grid
        n = len(s.species)
        hu, hv, hw, hz = pred
        g0u = (gr.grad_u() @ p0k.ravel()).reshape(hw.shape)
        g0v = (gr.grad_v() @ p0k.ravel()).reshape(hz.shape)
        gsu = [(gr.grad_u() @ p.ravel()).reshape(hw.shape) for p in pk]
        gsv = [(gr.grad_v() @ p.ravel()).reshape(hz.shape) for p in pk]
        ru, rv = fu.respond([g0u] + gsu), fv.respond([g0v] + gsv)
        result, lams, its = {}, [], 0
        for comp, f, links, hs, h0, r, lam in (("u", fu, gr.links_u(), hu, hw, ru, lam0[0]),
                                               ("v", fv, gr.links_v(), hv, hz, rv, lam0[1])):
            vel = [h0 - r[0]] + [hs[a] - r[a + 1] for a in range(n)]
            bounds = []
            for a in range(n):
                with s._species(a, cs_old[a]):
                    p_link = s._link_load(p_load[a], links)
                    tan = s._link_tan(links)
                finite = np.where(np.isinf(tan), 0.0, tan)
                bounds.append(np.where(np.isinf(tan), np.inf,
                                       s._h * finite * p_link * links.area))
            pairs = pair_bounds(links, cs_old, p_pair, s._pairs, s._h)
            if not any(np.any(bd > 0) for bd in bounds + [bd for _, _, bd in pairs]):
                result[comp] = [vel[k] + r[k] for k in range(n + 1)]
                lams.append(None)
                continue
            changes, res = joint_friction(
                links, f.minv, list(range(1, n + 1)), vel[1:], bounds, pairs, x0=lam,
                cache=self._fric_cache.setdefault(comp, {}),
                grad_tol=FRICTION_TOL * s.num.tol_velocity,
                max_iterations=friction_iterations(gr))
            if not res.converged:
                raise SubSolveFailed(
                    f"friction projection of the species did not converge (KKT error"
                    f" {res.kkt_error:.2e})", s.t, s.n, "friction")
            its += res.iterations
            new = []
            for kk in range(n + 1):
                dk = changes[kk].reshape(vel[kk].shape)
                if kk > 0:  # faces without the species: reset (as fluid.FluidPhase)
                    dk = np.where(f.free[kk - 1], dk, 0.0)
                new.append(vel[kk] + dk + r[kk])
            result[comp] = new
            lams.append(res.x)
        u, v = result["u"], result["v"]
        return ([u[a + 1] for a in range(n)], [v[a + 1] for a in range(n)], u[0], v[0]), \
            (lams[0], lams[1]), its

    @staticmethod
    def _species_faces(gr, cs, us, vs, frozen_u, frozen_v):
        """Face values ĉβ of every species' transport: donor cells, min(c_lo, c_hi) if frozen."""
        fu = np.array([np.where(frozen_u[a], np.minimum(c[:-1, :], c[1:, :]),
                                gr.upwind_u(c, us[a])) for a, c in enumerate(cs)])
        fv = np.array([np.where(frozen_v[a], np.minimum(c[:, :-1], c[:, 1:]),
                                gr.upwind_v(c, vs[a])) for a, c in enumerate(cs)])
        return fu, fv

    def _pressures_all(self, s, fu, fv, hat, uk, vk, faces_c, p0k, pk, cu, cv):
        """(v–vi) The fluid pressure and every species' packing pressure, one complementarity.

        Rows of the fluid (every cell but the reference one, p0 free):
            Σ_f A [(1 − c̄) u0 + Σβ ĉβ uβ]_f = 0,
        rows of species β where a flux can reach (pβ >= 0, the donor weights of
        :mod:`femgran.fv.species`, scaled by 1/Xβ):
            pβ >= 0 ⊥ Xβ δβ ΔV/(c Δt) + Σ_f A ωβ,f uβ,f >= 0,
        every velocity u_k = û_k − Σ_j R[k, j] ∇p_j with the per-face response R.
        """
        from femgran.fv.solver import PACKED, PACKING_TOL, SubSolveFailed
        from femgran.fv.species import _species_weights

        gr = s.grid
        n = len(s.species)
        nb = n + 1
        hu, hv, hw, hz = hat
        cs, cref, dt, vol = s.cs, s.c_star, s._h, gr.cell_volume
        ncell = gr.n_cells
        share, deficit = s._arrival_shares(uk, vk)
        packed = np.array([(deficit[a] <= (1.0 - PACKED) * share[a]) for a in range(n)])
        fcu, fcv = faces_c
        faces = self._faces(gr)
        (Du_lo, Du_hi), (Dv_lo, Dv_hi) = gr.div_u_sides(), gr.div_v_sides()
        Du, Dv = gr.div_u(), gr.div_v()
        entries = {"u": [], "v": []}
        q = [np.zeros(ncell)] * nb
        q0 = np.zeros(ncell)
        for comp, f, fc, hs, h0, vel in (("u", fu, fcu, hu, hw, uk), ("v", fv, fcv, hv, hz, vk)):
            o = 1.0 - f.c
            R = f.R  # (F, nb, nb)
            for j in range(nb):
                mix = o.ravel() * R[:, 0, j] + sum(fc[a].ravel() * R[:, a + 1, j]
                                                   for a in range(n))
                entries[comp].append((0, j, mix, mix))
            D = Du if comp == "u" else Dv
            q0 = q0 + D @ (o * h0 + sum(fc[a] * hs[a] for a in range(n))).ravel()
            lo_sl = (slice(None, -1), slice(None)) if comp == "u" else (slice(None),
                                                                         slice(None, -1))
            hi_sl = (slice(1, None), slice(None)) if comp == "u" else (slice(None),
                                                                        slice(1, None))
            D_lo, D_hi = (Du_lo, Du_hi) if comp == "u" else (Dv_lo, Dv_hi)
            for a in range(n):
                w_lo, w_hi = _species_weights(cs[a][lo_sl], cs[a][hi_sl], packed[a][lo_sl],
                                              packed[a][hi_sl], share[a][lo_sl],
                                              share[a][hi_sl], vel[a], cref)
                for j in range(nb):
                    entries[comp].append((a + 1, j, w_lo.ravel() * R[:, a + 1, j],
                                          w_hi.ravel() * R[:, a + 1, j]))
                q[a + 1] = q[a + 1] + D_lo @ (w_lo * hs[a]).ravel() + D_hi @ (w_hi * hs[a]).ravel()
        for a in range(n):
            q[a + 1] = q[a + 1] + (deficit[a] * vol / dt).ravel()
        q[0] = q0
        M = _assemble_n(faces, entries, ncell, nb)
        # rows of species β scaled by 1/Xβ (the monodisperse scale, as fv.species)
        scale = np.concatenate([np.ones(ncell)]
                               + [1.0 / np.maximum(share[a].ravel(), 1e-12) for a in range(n)])
        M = (sp.diags(scale) @ M).tocsr()
        qq = scale * np.concatenate(q)
        diag = M.diagonal()
        solid = diag[ncell:]
        solid_rows = np.nonzero(solid > 1e-12 * solid.max(initial=0.0))[0]
        fluid_rows = np.delete(np.arange(ncell), self.ref)
        rows = np.concatenate([fluid_rows, ncell + solid_rows])
        nf = fluid_rows.size
        sub = M[rows][:, rows]
        pinned = _islands(sub[nf:, nf:], solid_rows, packed.reshape(-1)[solid_rows], gr.ny)
        if pinned.size:
            solid_rows = np.setdiff1d(solid_rows, pinned)
            rows = np.concatenate([fluid_rows, ncell + solid_rows])
            sub = M[rows][:, rows]
        lower = np.concatenate([np.full(nf, -np.inf), np.zeros(solid_rows.size)])
        x0 = np.concatenate([p0k.ravel()[fluid_rows], pk.reshape(-1)[solid_rows]])
        tol = PACKING_TOL * vol / dt
        upper = np.full(rows.size, np.inf)
        sub = sub.tocsr()
        res = solve_box_qp(sub, qq[rows], lower, upper, x0=x0, grad_tol=tol,
                           cache=self._lcp_cache, permc_spec="MMD_AT_PLUS_A", max_iterations=100)
        if not res.converged:
            # the tolerance is on the volume rates themselves; the rows of a species were
            # scaled by 1/Xβ, which for a species of share Xβ << 1 asks 1/Xβ times more
            res = physical_kkt(sub, qq[rows], lower, upper, res, scale[rows], tol)
        if not res.converged:
            raise SubSolveFailed(
                f"fluid and species pressures did not converge (KKT error {res.kkt_error:.2e})",
                s.t, s.n, "p0")
        p0 = np.zeros(ncell)
        p = np.zeros(n * ncell)
        p0[fluid_rows] = res.x[:nf]
        p[solid_rows] = res.x[nf:]
        return p0.reshape(cs.shape[1:]), p.reshape(cs.shape), res.iterations


class _Coupling:
    """Per-face masses, drag and responses of one velocity component, N species (flattened).

    Attributes:
        ca: species face fractions (N, ...) (mean of the two cells); c: their sum; c0 = 1 − c.
        m: species face masses (N, ...) (kg/m); m0: fluid face mass γ0 (1 − c) ΔV.
        kappa: Kβ ΔV Δt (N, ...) (kg/m), zero where a species is not carried.
        free: faces that carry each species (N, ...); elsewhere its velocity is zero.
        minv: (F, N+1, N+1) inverse of the face's mass-and-drag matrix (fluid first), faces
            without a species included (their velocity is reset after a friction impulse).
        R: (F, N+1, N+1) velocity of constituent k per unit gradient of pressure j
            (p0 first, then p1..pN): ΔV Δt M⁻¹ B.
    """

    def __init__(self, ca, m, gamma0, kappa, live, vol, dt):
        n = ca.shape[0]
        shape = ca.shape[1:]
        self.shape = shape
        self.ca = ca
        self.c = ca.sum(0)
        self.c0 = 1.0 - self.c
        self.m = m
        self.m0 = gamma0 * self.c0 * vol
        self.kappa = np.where(live, kappa, 0.0)
        self.free = live
        nf = int(np.prod(shape))
        M = np.zeros((nf, n + 1, n + 1))
        kap = self.kappa.reshape(n, nf)
        M[:, 0, 0] = self.m0.ravel() + kap.sum(0)
        for a in range(n):
            M[:, 0, a + 1] = M[:, a + 1, 0] = -kap[a]
            M[:, a + 1, a + 1] = m[a].ravel() + kap[a]
        minv = np.linalg.inv(M)
        # a friction impulse still moves a face that carries no species, by 1/m of its floored
        # mass (decoupled: κ = 0), before its velocity is reset to zero (as fluid.FluidPhase);
        # a pressure does not move it
        self.minv = minv.copy()
        dead = ~live.reshape(n, nf)
        for a in range(n):
            minv[dead[a], a + 1, :] = 0.0
            minv[dead[a], :, a + 1] = 0.0
        B = np.zeros((nf, n + 1, n + 1))  # forces per unit volume −B ∇p
        c0 = self.c0.ravel()
        B[:, 0, 0] = c0
        for a in range(n):
            caf = ca[a].ravel()
            B[:, a + 1, 0] = caf
            for b in range(n):
                B[:, a + 1, b + 1] = caf + (c0 if a == b else 0.0)
        self.R = vol * dt * np.einsum("fij,fjk->fik", minv, B)

    def respond(self, grads):
        """R ∇p per constituent (fluid first) for the pressure gradients (p0 first)."""
        g = np.stack([x.ravel() for x in grads], axis=1)  # (F, N+1)
        r = np.einsum("fkj,fj->kf", self.R, g)
        return [ri.reshape(self.shape) for ri in r]


def _corrected(gr, fu, fv, hat, p0, ps):
    """Velocities after the pressure correction u_k = û_k − Σ_j R[k, j] ∇p_j."""
    hu, hv, hw, hz = hat
    n = len(hu)
    out = {}
    for comp, f, grad in (("u", fu, gr.grad_u()), ("v", fv, gr.grad_v())):
        grads = [(grad @ p0.ravel()).reshape(f.shape)] + [
            (grad @ p.ravel()).reshape(f.shape) for p in ps]
        out[comp] = f.respond(grads)
    un = [hu[a] - out["u"][a + 1] for a in range(n)]
    vn = [hv[a] - out["v"][a + 1] for a in range(n)]
    return un, vn, hw - out["u"][0], hz - out["v"][0]


def _species_mismatch(gr, assumed, new, un, vn, dt):
    """Volume error of the mixture rows from the donor cells of the new velocities.

    As :meth:`FluidPhase._donor_mismatch`, summed over species: the largest error of a cell
    (fraction of its volume per step) and every species' face share of it, (N, ...) each.
    """
    n = len(un)
    du = np.array([(new[0][a] - assumed[0][a]) * un[a] for a in range(n)])
    dv = np.array([(new[1][a] - assumed[1][a]) * vn[a] for a in range(n)])
    cell = float(np.abs(gr.divergence(du.sum(0), dv.sum(0))).max() * dt / gr.cell_volume)
    return cell, np.abs(du) * dt / gr.dx, np.abs(dv) * dt / gr.dy


def _assemble_n(faces, entries, n, nb):
    """The nb × nb block matrix pressure → volume rate (CSR), as fluid._assemble_blocks."""
    r_all, c_all, v_all = [], [], []
    for comp, items in entries.items():
        lo, hi, coef = faces[comp]
        for bi, bj, w_lo, w_hi in items:
            a_lo, a_hi = coef * w_lo, coef * w_hi
            ri, cj = bi * n, bj * n
            r_all += [ri + lo, ri + lo, ri + hi, ri + hi]
            c_all += [cj + lo, cj + hi, cj + hi, cj + lo]
            v_all += [a_lo, -a_lo, a_hi, -a_hi]
    return sp.csr_matrix((np.concatenate(v_all), (np.concatenate(r_all), np.concatenate(c_all))),
                         shape=(nb * n, nb * n))


def _solve_arrow(mats, k_dt, rhs, guess):
    """Solve the fluid–species predictor system with the arrow-shaped drag coupling.

    [[A0 + Σ diag(Kβ ΔV), −diag(Kβ ΔV)], [−diag(Kβ ΔV), Aβ + diag(Kβ ΔV)]], fluid first;
    BiCGSTAB preconditioned by the exact inverse of every face's (N+1)×(N+1) diagonal block,
    a direct solve as the fallback.
    """
    n = len(mats) - 1
    nf = k_dt.shape[1]
    blocks = [[None] * (n + 1) for _ in range(n + 1)]
    blocks[0][0] = mats[0] + sp.diags(k_dt.sum(0))
    for a in range(n):
        cpl = sp.diags(k_dt[a])
        blocks[a + 1][a + 1] = mats[a + 1] + cpl
        blocks[0][a + 1] = -cpl
        blocks[a + 1][0] = -cpl
    A = sp.bmat(blocks, format="csr")
    d = A.diagonal().reshape(n + 1, nf)
    P = np.zeros((nf, n + 1, n + 1))
    P[:, 0, 0] = d[0]
    for a in range(n):
        P[:, a + 1, a + 1] = d[a + 1]
        P[:, 0, a + 1] = P[:, a + 1, 0] = -k_dt[a]
    Pinv = np.linalg.inv(P)
    idx = np.arange(nf)
    rows = np.concatenate([i * nf + idx for i in range(n + 1) for _ in range(n + 1)])
    cols = np.concatenate([j * nf + idx for _ in range(n + 1) for j in range(n + 1)])
    vals = np.concatenate([Pinv[:, i, j] for i in range(n + 1) for j in range(n + 1)])
    Pm = sp.csr_matrix((vals, (rows, cols)), shape=A.shape)
    b = np.concatenate([r.ravel() for r in rhs])
    x0 = np.concatenate([g.ravel() for g in guess])
    x, ok = _bicgstab(A, b, x0, Pm, rtol=1e-12, maxiter=2000)
    if not ok or not np.all(np.isfinite(x)):
        x = spla.spsolve(A.tocsc(), b)
    return [x[i * nf:(i + 1) * nf] for i in range(n + 1)]
