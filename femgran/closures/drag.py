"""Fluid–solid drag: Dallavalle coefficient, Di Felice voidage function and the drag function.

The drag on solid species β is K_β (u0 − u_β) per unit mixture volume (thesis eq. 2.39), with

    K_β = 3/4 C_Dβ γ0/d_β |u0 − u_β| c_β f_β(c0)                          (2.41)
    C_Dβ = (0.63 + 4.8/√Re_dβ)²                                            (2.42)
    ζ_β = 3.7 − 0.65 exp[−(1.5 − log10 Re_dβ)²/2]                          (2.43)
    f_β(c0) = c0^(2 − ζ_β),   Re_dβ = ρ0 d_β |u0 − u_β|/μ0,   ρ0 = c0 γ0.

All functions take fields (NumPy arrays, floats or UFL expressions) and ``xp``
(:data:`~femgran.closures.xp.NP` or :data:`~femgran.closures.xp.UFL`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from femgran.closures._components import dimension, vector_component
from femgran.closures.xp import NP, XP

__all__ = [
    "DALLAVALLE_INERTIAL",
    "DALLAVALLE_VISCOUS",
    "RE_FLOOR",
    "FLUID_FRACTION_FLOOR",
    "particle_reynolds_number",
    "drag_coefficient",
    "di_felice_exponent",
    "voidage_function",
    "drag_function",
    "viscous_drag_limit",
    "slip_speed",
    "drag_work",
]

DALLAVALLE_INERTIAL = 0.63
"""Constant term of the square root of the Dallavalle drag coefficient (thesis eq. 2.42)."""

DALLAVALLE_VISCOUS = 4.8
"""Coefficient of 1/√Re_d in the square root of the Dallavalle drag coefficient (eq. 2.42)."""

RE_FLOOR = 1e-12
"""Smallest particle Reynolds number used where Re_d is divided by or its logarithm is taken.

At Re_d = 1e-12 the Di Felice exponent differs from its viscous limit 3.7 by about 1e-40, so
the floor changes no result; it only keeps log10 and 1/√Re_d finite when the slip is zero.
"""

FLUID_FRACTION_FLOOR = 1e-6
"""Smallest fluid volume fraction c0 used inside the drag function.

The drag function contains 1/√(c0) and c0^(2 − ζ) with 2 − ζ < 0, both singular at c0 = 0.
Physical states have c0 ≥ 1 − c* (about 0.2 for the densest binary mixtures); the floor only
keeps a numerically emptied cell finite.
"""


def particle_reynolds_number(
    c_fluid: Any,
    slip_speed: Any,
    diameter: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    xp: XP = NP,
) -> Any:
    """Modified particle Reynolds number Re_d = c0 γ0 d |u0 − u|/μ0, thesis text below eq. 2.11.

    It is built with the partial density of the fluid ρ0 = c0 γ0, not the material density.

    Args:
        c_fluid: fluid volume fraction c0 (-).
        slip_speed: slip speed |u0 − u| (m/s); its sign is ignored.
        diameter: grain diameter d (m).
        fluid_density: fluid material density γ0 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        xp: array language, NP or UFL.

    Returns:
        Re_d (-).
    """
    return c_fluid * fluid_density * diameter * xp.abs(slip_speed) / fluid_viscosity


def drag_coefficient(re_d: Any, xp: XP = NP, *, re_floor: float = RE_FLOOR) -> Any:
    """Dallavalle drag coefficient C_D = (0.63 + 4.8/√Re_d)², thesis eq. 2.42.

    C_D diverges like 23/Re_d in the viscous limit; Re_d is floored at ``re_floor`` so that the
    value stays finite. Use :func:`drag_function` for the drag itself, which is written so that
    the product C_D |u0 − u| never forms 0 × ∞.

    Args:
        re_d: modified particle Reynolds number (-).
        xp: array language, NP or UFL.
        re_floor: smallest Re_d used (-).

    Returns:
        C_D (-).
    """
    re = xp.maximum(re_d, re_floor)
    return (DALLAVALLE_INERTIAL + DALLAVALLE_VISCOUS / xp.sqrt(re)) ** 2


def di_felice_exponent(re_d: Any, xp: XP = NP, *, re_floor: float = RE_FLOOR) -> Any:
    """Di Felice voidage exponent ζ = 3.7 − 0.65 exp[−(1.5 − log10 Re_d)²/2], thesis eq. 2.43.

    The thesis prints "log"; the logarithm is the decimal one, as in Di Felice (1994): ζ has
    its minimum 3.05 at Re_d = 10^1.5 ≈ 31.6 and tends to 3.7 far from it on either side
    (viscous and inertial regimes). Re_d is floored at ``re_floor`` before the logarithm is
    taken.

    Args:
        re_d: modified particle Reynolds number (-).
        xp: array language, NP or UFL.
        re_floor: smallest Re_d used (-).

    Returns:
        ζ (-).
    """
    log_re = xp.log10(xp.maximum(re_d, re_floor))
    return 3.7 - 0.65 * xp.exp(-((1.5 - log_re) ** 2) / 2.0)


def voidage_function(c_fluid: Any, exponent: Any, xp: XP = NP) -> Any:
    """Di Felice voidage function f(c0) = c0^(2 − ζ), thesis text below eq. 2.42.

    This is the form printed with eq. 2.41. It is consistent with the dimensionless drag
    K̃ = 3/4 (0.63 √Re_d + 4.8)² c c0^(1 − ζ) of eq. 4.4: the extra 1/c0 there comes from the
    partial density inside Re_d.

    Args:
        c_fluid: fluid volume fraction c0 (-), > 0.
        exponent: Di Felice exponent ζ (-).
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        f(c0) (-).
    """
    return c_fluid ** (2.0 - exponent)


def drag_function(
    c_solid: Any,
    c_fluid: Any,
    slip_speed: Any,
    diameter: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    xp: XP = NP,
    *,
    fluid_fraction_floor: float = FLUID_FRACTION_FLOOR,
    re_floor: float = RE_FLOOR,
) -> Any:
    """Drag function K = 3/4 C_D γ0/d |u0 − u| c f(c0), thesis eq. 2.41 with 2.42–2.43.

    The drag force on the solid per unit mixture volume is K (u0 − u). C_D |u0 − u| is
    evaluated as (0.63 √|u0 − u| + 4.8 √(μ0/(ρ0 d)))², which equals the product of (2.42) and
    the slip but has no 0 × ∞ when the slip vanishes. As |u0 − u| → 0 the drag function tends
    to its finite viscous (Stokes–Darcy) limit, :func:`viscous_drag_limit`,

        K → 3/4 · 4.8² · μ0 γ0/(ρ0 d²) · c f(c0),   with ζ → 3.7,

    so the drag force K |u0 − u| vanishes linearly with the slip: K does not go to zero, the
    force does.

    Args:
        c_solid: volume fraction of the solid species c (-).
        c_fluid: fluid volume fraction c0 (-); floored at ``fluid_fraction_floor``.
        slip_speed: slip speed |u0 − u| (m/s); its sign is ignored.
        diameter: grain diameter d (m).
        fluid_density: fluid material density γ0 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        xp: array language, NP or UFL.
        fluid_fraction_floor: smallest c0 used (-).
        re_floor: smallest Re_d used in the Di Felice exponent (-).

    Returns:
        K (kg m⁻³ s⁻¹).
    """
    c0 = xp.maximum(c_fluid, fluid_fraction_floor)
    speed = xp.abs(slip_speed)
    partial_density = c0 * fluid_density
    re_d = particle_reynolds_number(c0, speed, diameter, fluid_density, fluid_viscosity, xp=xp)
    zeta = di_felice_exponent(re_d, re_floor=re_floor, xp=xp)
    cd_times_slip = (
        DALLAVALLE_INERTIAL * xp.sqrt(speed)
        + DALLAVALLE_VISCOUS * xp.sqrt(fluid_viscosity / (partial_density * diameter))
    ) ** 2
    voidage = voidage_function(c0, zeta, xp=xp)
    return 0.75 * cd_times_slip * fluid_density / diameter * c_solid * voidage


def viscous_drag_limit(
    c_solid: Any,
    c_fluid: Any,
    diameter: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    xp: XP = NP,
) -> Any:
    """Limit of the drag function as the slip vanishes, thesis eq. 2.41 at Re_d → 0.

    K₀ = 3/4 · 4.8² · μ0 γ0/(ρ0 d²) · c c0^(2 − 3.7) with ρ0 = c0 γ0: a Darcy-like linear drag
    whose permeability scales with d². :func:`drag_function` tends to this value as the slip
    goes to zero.

    Args:
        c_solid: volume fraction of the solid species c (-).
        c_fluid: fluid volume fraction c0 (-), > 0.
        diameter: grain diameter d (m).
        fluid_density: fluid material density γ0 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        K₀ (kg m⁻³ s⁻¹).
    """
    partial_density = c_fluid * fluid_density
    cd_times_slip = DALLAVALLE_VISCOUS**2 * fluid_viscosity / (partial_density * diameter)
    voidage = voidage_function(c_fluid, 3.7, xp=xp)
    return 0.75 * cd_times_slip * fluid_density / diameter * c_solid * voidage


def slip_speed(u_fluid: Any, u_solid: Any, xp: XP = NP, *, regularisation: float = 0.0) -> Any:
    """Slip speed √(|u0 − u|² + δ²) between the fluid and a solid species (m/s).

    With δ = 0 this is the |u0 − u_β| of thesis eqs. 2.41–2.45. A positive δ makes the speed
    differentiable at zero slip (for Newton's method); the drag function itself is finite there
    either way.

    Args:
        u_fluid: fluid velocity u0 (m/s): NumPy array of shape (..., d) or a UFL vector.
        u_solid: solid velocity u (m/s), same layout.
        xp: array language, NP or UFL.
        regularisation: δ (m/s), ≥ 0.

    Returns:
        The slip speed (m/s), shape (...) for NumPy.
    """
    squared = regularisation**2
    for i in range(dimension(u_fluid, xp)):
        diff = vector_component(u_fluid, i, xp) - vector_component(u_solid, i, xp)
        squared = squared + diff**2
    return xp.sqrt(squared)


def drag_work(drag_functions: Sequence[Any], slip_speeds: Sequence[Any], xp: XP = NP) -> Any:
    """Work of the drag forces Σ_β K_β |u0 − u_β|², the k–ε production of thesis eqs. 2.45–2.46.

    Args:
        drag_functions: K_β of every solid species (kg m⁻³ s⁻¹).
        slip_speeds: |u0 − u_β| of every solid species (m/s), in the same order.
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        Σ K_β |u0 − u_β|² (W/m³).
    """
    if len(drag_functions) != len(slip_speeds):
        raise ValueError(
            f"drag_work: {len(drag_functions)} drag functions but {len(slip_speeds)} slip speeds"
        )
    total: Any = 0.0
    for k_beta, speed in zip(drag_functions, slip_speeds, strict=True):
        total = total + k_beta * speed**2
    return total
