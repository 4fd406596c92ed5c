"""Physics tests of the closures (NumPy side), each against an independent hand computation.

Every expected value below is computed from the thesis formula written out again with the
``math`` module (or by hand), never by calling the closure under test.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from femgran import closures as cl
from femgran.closures import drag, kinetic, packing, scales, turbulence

# A closure that divides by zero or takes the log of zero somewhere emits a RuntimeWarning;
# the guards are meant to prevent exactly that, so it fails the test.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

WATER = {"fluid_density": 1000.0, "fluid_viscosity": 1.0e-3}
AIR = {"fluid_density": 1.2, "fluid_viscosity": 1.2 * 1.7e-5}  # table 3.1: ν = 1.7e-5 m²/s


# --------------------------------------------------------------------------------------------
# drag (2.41–2.43)


def _drag_by_hand(c, c0, slip, d, gamma0, mu0):
    """Eq. 2.41 literally: 3/4 C_D γ0/d |Δu| c c0^(2−ζ), with C_D and ζ from 2.42–2.43."""
    re = c0 * gamma0 * d * slip / mu0
    cd = (0.63 + 4.8 / math.sqrt(re)) ** 2
    zeta = 3.7 - 0.65 * math.exp(-((1.5 - math.log10(re)) ** 2) / 2)
    return 0.75 * cd * gamma0 / d * slip * c * c0 ** (2 - zeta)


def test_reynolds_number_uses_partial_density():
    re = drag.particle_reynolds_number(0.4, 0.1, 3e-3, **WATER)
    assert re == pytest.approx(0.4 * 1000 * 3e-3 * 0.1 / 1e-3)  # = 120
    assert drag.particle_reynolds_number(0.4, -0.1, 3e-3, **WATER) == pytest.approx(120.0)


def test_dallavalle_coefficient_at_re_100():
    assert drag.drag_coefficient(100.0) == pytest.approx((0.63 + 4.8 / 10.0) ** 2)  # 1.2321
    assert drag.drag_coefficient(100.0) == pytest.approx(1.2321)
    # Viscous limit: C_D Re → 4.8² = 23.04.
    assert drag.drag_coefficient(1e-8) * 1e-8 == pytest.approx(23.04, rel=1e-3)


def test_di_felice_exponent():
    assert drag.di_felice_exponent(10**1.5) == pytest.approx(3.05, abs=1e-12)
    assert drag.di_felice_exponent(1.0) == pytest.approx(3.7 - 0.65 * math.exp(-1.125))
    # Both far limits tend to 3.7; the floor keeps Re = 0 finite.
    assert drag.di_felice_exponent(1e-6) == pytest.approx(3.7, abs=1e-9)
    assert drag.di_felice_exponent(1e9) == pytest.approx(3.7, abs=1e-9)
    assert drag.di_felice_exponent(0.0) == pytest.approx(3.7, abs=1e-12)


def test_drag_function_three_mm_beads_in_water():
    c, c0, slip, d = 0.6, 0.4, 0.1, 3e-3
    k = drag.drag_function(c, c0, slip, d, **WATER)
    assert k == pytest.approx(_drag_by_hand(c, c0, slip, d, 1000.0, 1e-3), rel=1e-12)
    # By hand: Re = 120, C_D = 1.1410, ζ = 3.1504, f = 0.4^−1.1504 = 2.869, K ≈ 4.91e4.
    assert k == pytest.approx(4.91e4, rel=2e-3)


def test_drag_function_matches_literal_form_over_regimes():
    for slip in (1e-6, 1e-3, 0.05, 1.0, 30.0):
        for c, c0 in ((0.6, 0.4), (0.05, 0.95), (0.3, 0.7)):
            for fluid in (WATER, AIR):
                k = drag.drag_function(c, c0, slip, 7e-4, **fluid)
                expected = _drag_by_hand(
                    c, c0, slip, 7e-4, fluid["fluid_density"], fluid["fluid_viscosity"]
                )
                assert k == pytest.approx(expected, rel=1e-10)


def test_drag_force_vanishes_with_slip_and_k_tends_to_viscous_limit():
    c, c0, d = 0.6, 0.4, 3e-3
    # K₀ = 3/4 · 4.8² · μ0 γ0/(ρ0 d²) · c · c0^(2 − 3.7), by hand.
    k0 = 0.75 * 4.8**2 * 1e-3 * 1000.0 / (c0 * 1000.0 * d**2) * c * c0 ** (2 - 3.7)
    assert drag.viscous_drag_limit(c, c0, d, **WATER) == pytest.approx(k0, rel=1e-12)
    slips = np.array([1e-1, 1e-2, 1e-4, 1e-6, 1e-9, 1e-12, 0.0])
    k = drag.drag_function(c, c0, slips, d, **WATER)
    assert np.all(np.isfinite(k))
    assert k[-1] == pytest.approx(k0, rel=1e-9)
    assert abs(k[-2] / k0 - 1) < 1e-4
    force = k * slips
    assert force[-1] == 0.0
    assert np.all(np.diff(force) < 0)  # monotonically down to zero
    assert force[-2] == pytest.approx(k0 * 1e-12, rel=1e-4)  # linearly: K₀ |Δu|


def test_drag_is_zero_without_solid_and_finite_without_fluid():
    assert drag.drag_function(0.0, 1.0, 0.3, 3e-3, **WATER) == 0.0
    k = drag.drag_function(0.6, 0.0, 0.3, 3e-3, **WATER)
    assert np.isfinite(k) and k > 0


def test_drag_arrays_and_scalars_agree():
    c = np.array([[0.1, 0.3], [0.5, 0.6]])
    slip = np.array([[0.0, 0.01], [0.1, 1.0]])
    k = drag.drag_function(c, 1 - c, slip, 2e-4, **AIR)
    assert k.shape == (2, 2)
    for idx in np.ndindex(c.shape):
        scalar = drag.drag_function(float(c[idx]), 1 - float(c[idx]), float(slip[idx]), 2e-4, **AIR)
        assert k[idx] == pytest.approx(scalar, rel=1e-14)


def test_slip_speed_and_drag_work():
    u0 = np.array([[3.0, 4.0], [1.0, 1.0]])
    u1 = np.zeros((2, 2))
    np.testing.assert_allclose(drag.slip_speed(u0, u1), [5.0, math.sqrt(2.0)])
    assert drag.slip_speed(u0, u0, regularisation=1e-3)[0] == pytest.approx(1e-3)
    assert drag.drag_work([2.0, 3.0], [0.5, 2.0]) == pytest.approx(2 * 0.25 + 3 * 4.0)
    with pytest.raises(ValueError, match="2 drag functions but 1"):
        drag.drag_work([1.0, 2.0], [1.0])


# --------------------------------------------------------------------------------------------
# packing (2.50–2.54)


def _c_star_by_hand(r, x2, c=0.6):
    if x2 <= 1 / (2 - c):
        return (1 - math.sqrt(r)) * c * (1 - c) * (2 - c) * x2 + c
    return (1 - math.sqrt(r)) * c * (2 - c) * (1 - x2) + c


def test_apollonian_ratio():
    assert packing.APOLLONIAN_RATIO == pytest.approx(0.1547005, abs=1e-7)


def test_sieving_factor_limits():
    assert packing.sieving_factor(0.0, 0.5, 0.07) == 1.0
    assert packing.sieving_factor(0.3, 0.0, 0.07) == 1.0
    assert packing.sieving_factor(0.3, 0.4, 1.0) == 1.0
    assert packing.sieving_factor(0.3, 0.4, 0.07) == pytest.approx(
        math.exp(-1.4 * 0.3 * 0.4 * 0.93)
    )
    # Smaller size ratio, stronger sieving; σ = 0 switches it off.
    assert packing.sieving_factor(0.3, 0.4, 0.07) < packing.sieving_factor(0.3, 0.4, 0.23) < 1
    assert packing.sieving_factor(0.3, 0.4, 0.07, sigma=0.0) == 1.0


def test_mixture_packing_end_points_and_monosized():
    for r in (0.07, 0.22, 0.5):
        assert packing.mixture_packing(r, 0.0) == pytest.approx(0.6)
        assert packing.mixture_packing(r, 1.0) == pytest.approx(0.6)
    x2 = np.linspace(0, 1, 11)
    np.testing.assert_allclose(packing.mixture_packing(1.0, x2), 0.6)


def test_mixture_packing_hand_values_and_continuity():
    for r in (0.07, 0.22):
        for x2 in (0.1, 0.5, 0.7, 0.8, 0.95):
            assert packing.mixture_packing(r, x2) == pytest.approx(_c_star_by_hand(r, x2))
        x_star = packing.optimal_large_fraction(0.6)
        assert x_star == pytest.approx(1 / 1.4)
        below = packing.mixture_packing(r, x_star)
        above = packing.mixture_packing(r, x_star + 1e-12)
        assert above == pytest.approx(below, abs=1e-10)
        assert below == pytest.approx(0.6 + (1 - math.sqrt(r)) * 0.6 * 0.4)


def test_optimal_packing_near_28_percent_small_for_ratio_007():
    # Thesis figure 2.2 and §5.2: the optimum lies near 27–28 % small grains for d1/d2 = 0.07.
    x1 = np.linspace(0.0, 1.0, 100001)
    c_star = packing.mixture_packing(0.07, 1 - x1)
    x1_best = x1[np.argmax(c_star)]
    assert x1_best == pytest.approx(1 - 1 / 1.4, abs=2e-5)  # 0.2857
    assert 0.27 <= x1_best <= 0.29
    assert c_star.max() == pytest.approx(0.6 + (1 - math.sqrt(0.07)) * 0.24, rel=1e-5)  # 0.7765


def test_large_fraction_guard():
    assert packing.large_fraction(0.0, 0.0) == 0.0
    assert packing.mixture_packing(0.07, packing.large_fraction(0.0, 0.0)) == pytest.approx(0.6)
    assert packing.large_fraction(0.2, 0.6) == pytest.approx(0.75)


def test_species_limits():
    c1, c2, r = 0.1, 0.5, 0.233
    c_star = _c_star_by_hand(r, c2 / (c1 + c2))
    eta = math.exp(-1.4 * c1 * c2 * (1 - r))
    lim1, lim2 = packing.species_packing_limits(c1, c2, r)
    assert lim1 == pytest.approx(c_star - c2)
    assert lim2 == pytest.approx(eta * c_star - c1)
    # σ = 0 is eq. 2.51: c_α* = c* − c_β.
    lim1, lim2 = packing.species_packing_limits(c1, c2, r, sigma=0.0)
    assert (lim1, lim2) == (pytest.approx(c_star - c2), pytest.approx(c_star - c1))


# Branch table of eq. 2.54 (small) and eq. 2.52 (large), decided by hand:
#   r = 0.233 ≥ r_A: small packed iff c1 + c2 ≥ c*; large packed iff c1 + c2 ≥ η c*.
#   r = 0.067 < r_A: fill = (1 − √r) c (1 − c) = 0.1779.
BRANCH_TABLE = [
    # (c1, c2, d1/d2, small packed, large packed, why)
    (0.15, 0.55, 0.233, True, True, "c1 + c2 = 0.70 ≥ c* = 0.693"),
    (0.10, 0.50, 0.233, False, False, "c1 + c2 = 0.60 < η c* = 0.637 < c* = 0.672"),
    (0.05, 0.58, 0.233, False, True, "η c* = 0.615 ≤ 0.63 < c* = 0.6345: fines percolate"),
    (0.20, 0.60, 0.067, True, True, "c2 ≥ c and c1 = 0.20 ≥ fill 0.178"),
    (0.10, 0.60, 0.067, False, True, "c2 ≥ c, voids not filled: sifting although c1 ≥ c* − c2"),
    (0.25, 0.50, 0.067, False, True, "c2 < c, c1 = 0.25 < c* − c2 = 0.266; 0.75 ≥ η c* = 0.651"),
    (0.28, 0.50, 0.067, True, True, "c2 < c and c1 = 0.28 ≥ c* − c2 = 0.260"),
    (0.00, 0.00, 0.233, False, False, "no grains"),
    (0.00, 0.60, 0.233, True, True, "monosized large at c: both limits met (c1* = 0)"),
]


@pytest.mark.parametrize(("c1", "c2", "r", "small", "large", "why"), BRANCH_TABLE)
def test_packed_criterion_branch_table(c1, c2, r, small, large, why):
    assert bool(packing.small_packed(c1, c2, r)) is small, why
    assert bool(packing.large_packed(c1, c2, r)) is large, why


def test_packed_criterion_vectorised_matches_table():
    c1, c2, r, small, large, _ = (np.array(col) for col in zip(*BRANCH_TABLE, strict=True))
    np.testing.assert_array_equal(packing.small_packed(c1, c2, r), small)
    np.testing.assert_array_equal(packing.large_packed(c1, c2, r), large)


def test_sifting_threshold_is_the_exact_apollonian_ratio():
    # d1/d2 = 0.152 lies between the printed 0.15 and 2/√3 − 1 = 0.1547: it sifts by default,
    # and does not with the rounded threshold of eq. 2.54 as printed.
    c1, c2, r = 0.10, 0.60, 0.152
    assert not packing.small_packed(c1, c2, r)
    assert packing.small_packed(c1, c2, r, sifting_ratio=0.15)


def test_monodisperse_limits_and_split_invariance():
    rng = np.random.default_rng(3)
    c = rng.uniform(0.0, 0.35, size=(3, 50))
    limits = packing.monodisperse_packing_limits(list(c))
    packed_each = [c[a] >= limits[a] for a in range(3)]
    total_packed = c.sum(axis=0) >= 0.6
    for packed in packed_each:
        np.testing.assert_array_equal(packed, total_packed)
    assert packing.monodisperse_packing_limits([0.6]) == [pytest.approx(0.6)]
    # Two identical species (d1 = d2) of the binary model give the same limits.
    lim1, lim2 = packing.species_packing_limits(0.2, 0.3, 1.0)
    mono = packing.monodisperse_packing_limits([0.2, 0.3])
    assert (lim1, lim2) == (pytest.approx(mono[0]), pytest.approx(mono[1]))


# --------------------------------------------------------------------------------------------
# kinetic theory (2.21–2.24), μ(I) and the viscosity clip


def test_radial_distribution_values_and_divergence():
    assert kinetic.radial_distribution(0.0) == 1.0
    assert kinetic.radial_distribution(0.3) == pytest.approx(1 / (1 - (0.3 / 0.64) ** (1 / 3)))
    # Grows without bound toward c_M: g ≈ 3/ε at c = c_M (1 − ε).
    eps = np.array([1e-2, 1e-4, 1e-6, 1e-8])
    g = kinetic.radial_distribution(0.64 * (1 - eps), clip=1 - 1e-12)
    assert np.all(np.diff(g) > 0)
    np.testing.assert_allclose(g * eps / 3, 1.0, rtol=1e-2)
    # The clip keeps it finite (and real) at and beyond c_M and below 0.
    g_cap = 1 / (1 - 0.999 ** (1 / 3))
    assert kinetic.radial_distribution(0.64) == pytest.approx(g_cap)
    assert kinetic.radial_distribution(0.9) == pytest.approx(g_cap)
    assert kinetic.radial_distribution(-0.01) == 1.0


def test_collisional_factors():
    c, e = 0.5, 0.95
    g = 1 / (1 - (c / 0.64) ** (1 / 3))
    assert kinetic.collisional_pressure_factor(c, e) == pytest.approx(2 * c**2 * 1.95 * g)
    assert kinetic.collisional_viscosity_factor(c, e) == pytest.approx(
        2 / (5 * math.sqrt(math.pi)) * c**2 * 3 * 1.95 * g
    )


def test_shear_rate_of_elementary_flows():
    s, a, w = 2.5, 0.7, 3.0
    simple_shear = np.array([[0.0, s], [0.0, 0.0]])  # u = (s y, 0)
    rotation = np.array([[0.0, -w], [w, 0.0]])
    extension = np.array([[a, 0.0], [0.0, -a]])
    expansion = np.array([[a, 0.0], [0.0, a]])
    assert kinetic.shear_rate(simple_shear) == pytest.approx(s)
    assert kinetic.shear_rate(-simple_shear) == pytest.approx(s)
    assert kinetic.shear_rate(rotation) == pytest.approx(0.0, abs=1e-14)
    assert kinetic.shear_rate(extension) == pytest.approx(2 * a)  # √(2 D:D)
    # Compressible: ½|(tr γ̇)² − γ̇:γ̇ᵀ| = ½|16a² − 8a²| → 2a.
    assert kinetic.shear_rate(expansion) == pytest.approx(2 * a)
    np.testing.assert_allclose(
        kinetic.shear_rate_tensor(simple_shear), [[0.0, s], [s, 0.0]], atol=0
    )
    shear_3d = np.zeros((3, 3))
    shear_3d[0, 2] = s
    assert kinetic.shear_rate(shear_3d) == pytest.approx(s)


def test_deviatoric_shear_rate_drops_the_volumetric_part():
    s, a = 2.5, 0.7
    simple_shear = np.array([[0.0, s], [0.0, 0.0]])
    expansion = np.array([[a, 0.0], [0.0, a]])
    uniaxial = np.array([[0.0, 0.0], [0.0, a]])  # ∂v/∂y = a
    dev = kinetic.deviatoric_shear_rate
    assert dev(simple_shear) == pytest.approx(s)  # = the thesis's invariant in simple shear
    assert dev(expansion) == pytest.approx(0.0, abs=1e-15)  # the thesis's: 2a
    assert kinetic.shear_rate(uniaxial) == pytest.approx(0.0, abs=1e-15)
    assert dev(uniaxial) == pytest.approx(a)
    rng = np.random.default_rng(1)
    grads = rng.normal(size=(6, 2, 2))
    np.testing.assert_array_equal(kinetic.collisional_shear_rate(grads, "thesis"),
                                  kinetic.shear_rate(grads))
    np.testing.assert_array_equal(kinetic.collisional_shear_rate(grads, "deviatoric"),
                                  dev(grads))
    with pytest.raises(ValueError, match="physics.collisional_rate"):
        kinetic.collisional_shear_rate(grads, "volumetric")


def test_shear_rate_on_a_field_of_points():
    rng = np.random.default_rng(0)
    grads = rng.normal(size=(4, 5, 2, 2))
    rates = kinetic.shear_rate(grads)
    assert rates.shape == (4, 5)
    for idx in np.ndindex(4, 5):
        g = grads[idx]
        gam = g + g.T
        expected = math.sqrt(0.5 * abs(np.trace(gam) ** 2 - np.sum(gam * gam.T)))
        assert rates[idx] == pytest.approx(expected)


def test_collisional_pressure_and_viscosity():
    c, e, d, gamma1, rate = 0.55, 0.95, 3e-3, 2500.0, 20.0
    temperature = kinetic.granular_temperature(rate, d)
    assert temperature == pytest.approx((d * rate) ** 2)
    g = 1 / (1 - (c / 0.64) ** (1 / 3))
    f_a = 2 * c**2 * (1 + e) * g
    f_b = 2 / (5 * math.sqrt(math.pi)) * c**2 * 3 * (1 + e) * g
    assert kinetic.collisional_pressure(c, temperature, gamma1, e) == pytest.approx(
        gamma1 * f_a * (d * rate) ** 2
    )
    assert kinetic.collisional_viscosity(c, temperature, d, gamma1, e) == pytest.approx(
        gamma1 * d * f_b * d * rate
    )


def test_mu_of_i_limits():
    mu_s, dmu, i0 = math.tan(math.radians(26)), 0.26, 0.279
    assert kinetic.mu_of_i(0.0, mu_s, dmu, i0) == pytest.approx(mu_s)
    assert kinetic.mu_of_i(1e-12, mu_s, dmu, i0) == pytest.approx(mu_s, abs=1e-11)
    assert kinetic.mu_of_i(1e12, mu_s, dmu, i0) == pytest.approx(mu_s + dmu, abs=1e-11)
    assert kinetic.mu_of_i(i0, mu_s, dmu, i0) == pytest.approx(mu_s + dmu / 2)
    # Constant friction is μ(I) with Δμ = 0.
    np.testing.assert_allclose(kinetic.mu_of_i(np.logspace(-6, 3), mu_s, 0.0, i0), mu_s)


def test_inertial_number_and_zero_pressure():
    i = kinetic.inertial_number(10.0, 1000.0, 3e-3, 2500.0)
    assert i == pytest.approx(3e-3 * 10.0 / math.sqrt(1000.0 / 2500.0))
    i_free = kinetic.inertial_number(10.0, 0.0, 3e-3, 2500.0)
    assert np.isfinite(i_free) and i_free > 1e3
    mu = kinetic.mu_of_i(i_free, 0.49, 0.26, 0.279)
    assert mu == pytest.approx(0.49 + 0.26, rel=1e-3)
    assert kinetic.inertial_number(0.0, 0.0, 3e-3, 2500.0) == 0.0


def test_viscosity_floor_three_mm():
    eta_min = kinetic.viscosity_floor(0.6 * 2500.0, 3e-3)
    assert eta_min == pytest.approx(1500 * math.sqrt(9.81) * 3e-3**1.5)
    assert eta_min == pytest.approx(0.77, abs=0.01)  # DESIGN.md §3.1 item 3


def test_regularised_viscosity_clip():
    mu, p, lo, hi, delta = 0.5, 2000.0, 0.77, 1e4, 1e-3
    assert kinetic.regularised_viscosity(mu, p, 10.0, lo, hi, delta) == pytest.approx(
        mu * p / math.sqrt(100.0 + 1e-6)
    )
    assert kinetic.regularised_viscosity(mu, p, 0.0, lo, hi, delta) == hi  # static zone: cap
    assert kinetic.regularised_viscosity(mu, 1.0, 1e3, lo, hi, delta) == lo  # fast: floor
    assert kinetic.regularised_viscosity(mu, -5.0, 1.0, lo, hi, delta) == lo
    rates = np.array([0.0, 1.0, 1e6])
    eta = kinetic.regularised_viscosity(mu, p, rates, lo, hi, delta)
    assert eta.shape == (3,) and np.all((eta >= lo) & (eta <= hi))


# --------------------------------------------------------------------------------------------
# k–ε (2.44–2.46)


def test_k_epsilon_constants():
    k_eps = turbulence.STANDARD_K_EPSILON
    assert (k_eps.c_mu, k_eps.c1_eps, k_eps.c2_eps, k_eps.sigma_k, k_eps.sigma_eps) == (
        0.09,
        1.44,
        1.92,
        1.0,
        1.3,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        k_eps.c_mu = 0.1  # type: ignore[misc]


def test_eddy_viscosity_at_walls_and_hand_value():
    rho0 = 0.4 * 1000.0
    assert turbulence.eddy_viscosity(rho0, 0.0, 0.0) == 0.0
    mu_t = turbulence.eddy_viscosity(rho0, np.array([0.0, 0.0, 0.02]), np.array([0.0, 1.0, 0.5]))
    assert np.all(np.isfinite(mu_t))
    np.testing.assert_allclose(mu_t, [0.0, 0.0, rho0 * 0.09 * 0.02**2 / 0.5])


def test_shear_production_in_simple_shear():
    s, mu_t = 4.0, 0.3
    grad = np.array([[0.0, s], [0.0, 0.0]])
    assert turbulence.shear_production(mu_t, grad) == pytest.approx(mu_t * s**2)
    # P = 2 μT D:D ≥ 0 for any gradient.
    rng = np.random.default_rng(1)
    grads = rng.normal(size=(20, 3, 3))
    prod = turbulence.shear_production(1.0, grads)
    sym = 0.5 * (grads + grads.swapaxes(-1, -2))
    np.testing.assert_allclose(prod, 2 * np.einsum("nij,nij->n", sym, sym))


def test_k_and_epsilon_sources_split():
    rho0, k, eps, prod, work = 400.0, 0.02, 0.5, 3.0, 1.5
    src = turbulence.k_source(rho0, k, eps, prod, work)
    assert src.production == pytest.approx(prod + work)
    assert src.destruction(k) == pytest.approx(rho0 * eps)
    assert src.value(k) == pytest.approx(prod + work - rho0 * eps)
    src = turbulence.epsilon_source(rho0, k, eps, prod, work)
    assert src.production == pytest.approx(1.44 * eps / k * (prod + work))
    assert src.destruction(eps) == pytest.approx(1.92 * rho0 * eps**2 / k)
    assert src.coefficient >= 0


def test_sources_vanish_at_walls_without_nan():
    zeros = np.zeros(3)
    for src in (
        turbulence.k_source(400.0, zeros, zeros, zeros, zeros),
        turbulence.epsilon_source(400.0, zeros, zeros, zeros, zeros),
    ):
        np.testing.assert_array_equal(src.production, 0.0)
        np.testing.assert_array_equal(src.coefficient, 0.0)


# --------------------------------------------------------------------------------------------
# scales and dimensionless groups (4.1, 4.5, 4.9, 5.1–5.3)


def test_reduced_gravity_and_scales():
    assert scales.reduced_gravity(2500.0) == pytest.approx(9.81)
    assert scales.reduced_gravity(2500.0, 1000.0) == pytest.approx(0.6 * 9.81)
    g_red, h0 = 0.6 * 9.81, 0.3
    assert scales.time_scale(h0, g_red) == pytest.approx(math.sqrt(h0 / g_red))
    assert scales.velocity_scale(h0, g_red) == pytest.approx(math.sqrt(g_red * h0))
    sc = scales.Scales.from_column(h0, 2500.0, 1000.0, mixture_packing=0.6)
    assert sc.length == h0
    assert sc.velocity * sc.time == pytest.approx(h0)
    assert sc.solid_pressure == pytest.approx(0.6 * 2500 * g_red * h0)
    assert sc.fluid_pressure == pytest.approx(1000 * g_red * h0)
    assert sc.turbulent_energy == pytest.approx(sc.velocity**2)
    assert sc.dissipation == pytest.approx(sc.velocity**3 / h0)  # units of ε: m²/s³
    assert sc.dissipation * sc.time == pytest.approx(sc.turbulent_energy)


def test_dimensionless_groups_hand_values():
    # Table 3.1 set 1: 3 mm glass beads in air.
    d, gamma1, gamma0, nu0 = 3e-3, 2500.0, 1.2, 1.7e-5
    mu0 = gamma0 * nu0
    assert scales.density_number(gamma1, gamma0) == pytest.approx(1.2 / 2500)
    ar = scales.archimedes_number(d, gamma1, gamma0, mu0)
    assert ar == pytest.approx((gamma1 - gamma0) * 9.81 * d**3 / (gamma0 * nu0**2))
    assert ar == pytest.approx(1.91e6, rel=5e-3)
    g_red, h0 = scales.reduced_gravity(gamma1, gamma0), 0.2
    u = math.sqrt(g_red * h0)
    assert scales.collisional_reynolds_number(h0, gamma1, 0.5, g_red) == pytest.approx(
        0.6 * gamma1 * h0 * u / 0.5
    )
    assert scales.fluid_reynolds_number(h0, gamma0, mu0, g_red, 1e-3) == pytest.approx(
        gamma0 * h0 * u / (mu0 + 1e-3)
    )
    assert scales.froude_abscissa(ar, 1.2 / 2500) == pytest.approx(
        math.log10(ar / (1.2 / 2500) ** 2 + 1)
    )


def test_equivalent_height_and_froude():
    h0 = 0.3
    u_free_fall = math.sqrt(2 * 9.81 * h0)  # frictionless dry front, §5.1.2
    h_e = scales.equivalent_height(u_free_fall)
    assert h_e == pytest.approx(h0)
    assert scales.froude_number(u_free_fall, 9.81, h_e) == pytest.approx(1.0)
    assert scales.froude_number(1.0, 0.6 * 9.81, 0.1) == pytest.approx(
        1 / math.sqrt(1.2 * 9.81 * 0.1)
    )


def test_equivalent_height_fit():
    for a in (1.0, 2.0, 3.0):
        assert scales.equivalent_height_ratio(a) == pytest.approx(0.4)
    assert scales.equivalent_height_ratio(16.0) == pytest.approx(0.76 * 16**-0.58)
    np.testing.assert_allclose(
        scales.equivalent_height_ratio(np.array([2.0, 8.0])), [0.4, 0.76 * 8**-0.58]
    )
    # Eq. 5.2 as printed is NOT exactly continuous at a = 3: the power law gives
    # 0.76 · 3^−0.58 = 0.4018 against 0.4, a jump of 0.44 %. We keep the thesis's numbers.
    jump = scales.equivalent_height_ratio(3.0 + 1e-12) - scales.equivalent_height_ratio(3.0)
    assert jump == pytest.approx(0.76 * 3**-0.58 - 0.4, abs=1e-9)
    assert 0.0 < jump < 0.005 * 0.4 + 1e-12
    with pytest.raises(ValueError, match=r"\[1, 16\]"):
        scales.equivalent_height_ratio(0.5)
    with pytest.raises(ValueError, match=r"\[1, 16\]"):
        scales.equivalent_height_ratio(np.array([2.0, 20.0]))
    assert scales.equivalent_height_ratio(20.0, extrapolate=True) == pytest.approx(0.76 * 20**-0.58)


def test_stokes_numbers():
    tau = scales.particle_response_time(3e-3, 2500.0, 1e-3)
    assert tau == pytest.approx(2500 * 9e-6 / 0.018)  # 1.25 s
    g_red = scales.reduced_gravity(2500.0, 1000.0)
    st_coarse = scales.stokes_number(3e-3, 2500.0, 1e-3, 0.3, g_red)
    st_fine = scales.stokes_number(2e-4, 2500.0, 1e-3, 0.3, g_red)
    assert st_coarse == pytest.approx(1.25 / math.sqrt(0.3 / g_red))
    assert st_coarse > 1 > st_fine  # fine grains in water follow the fluid (dense suspension)
    st_av = scales.avalanche_stokes_number(3e-3, 2500.0, 1000.0, 1e-3)
    assert st_av == pytest.approx(
        math.sqrt(2500 * 1500 * 9.81 * 27e-9) / (18 * math.sqrt(2) * 1e-3)
    )
    assert scales.density_ratio_number(2500.0, 1000.0) == pytest.approx(math.sqrt(2.5))


# --------------------------------------------------------------------------------------------
# the package


def test_public_names_are_re_exported():
    for name in cl.__all__:
        assert hasattr(cl, name), name
    for module in (drag, packing, kinetic, turbulence, scales):
        for name in module.__all__:
            assert getattr(cl, name) is getattr(module, name), name


def test_scalars_and_arrays_both_work():
    c = np.array([0.1, 0.4, 0.6])
    cases = [
        lambda v: drag.drag_function(v, 1 - v, 0.05, 1e-3, **WATER),
        lambda v: packing.mixture_packing(0.2, v),
        lambda v: packing.sieving_factor(v, 0.6 - v, 0.2),
        lambda v: kinetic.radial_distribution(v),
        lambda v: kinetic.collisional_pressure(v, 1e-4, 2500.0, 0.95),
        lambda v: turbulence.eddy_viscosity(1000.0, v, 2 * v),
    ]
    for fn in cases:
        vec = fn(c)
        assert np.shape(vec) == (3,)
        for i, ci in enumerate(c):
            assert float(fn(float(ci))) == pytest.approx(vec[i], rel=1e-14)
