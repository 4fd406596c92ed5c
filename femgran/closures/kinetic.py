"""Rate-dependent solid stresses: Jenkins–Savage collisional stress, μ(I) friction, viscosity clip.

Collisional part of the solid stress (thesis §2.2.3):

    T^c_ij = −p_c δ_ij + 2 μ_c γ̇_ij,   γ̇_ij = ∂_j u_i + ∂_i u_j              (2.21)
    p_c = γ1 f_a T,   μ_c = γ1 d f_b √T,   T = (d γ̇)²                        (2.21, 2.24)
    f_a = 2 c² (1 + e) g(c),   f_b = 2/(5√π) c² (2 + δ)(1 + e) g(c)          (2.22)
    g(c) = [1 − (c/c_M)^(1/3)]^(−1),   c_M = 0.64                             (2.23)

and the μ(I) friction with its regularised, clipped viscosity used by femgran's tensor form
(DESIGN.md §2 and §3.1 item 3). Velocity gradients are NumPy arrays of shape (..., d, d) with
``grad[..., i, j] = ∂u_i/∂x_j``, or UFL tensors such as ``ufl.grad(u)``.
"""

from __future__ import annotations

from typing import Any

from femgran.closures._components import dimension, tensor_component, transpose
from femgran.closures.scales import STANDARD_GRAVITY
from femgran.closures.xp import NP, XP

__all__ = [
    "DENSE_PACKING",
    "RADIAL_CLIP",
    "LUN_DELTA",
    "PRESSURE_FLOOR",
    "radial_distribution",
    "collisional_pressure_factor",
    "collisional_viscosity_factor",
    "shear_rate_tensor",
    "shear_rate",
    "deviatoric_shear_rate",
    "collisional_shear_rate",
    "COLLISIONAL_RATES",
    "granular_temperature",
    "collisional_pressure",
    "collisional_viscosity",
    "collisional_number",
    "inertial_number",
    "mu_of_i",
    "viscosity_floor",
    "regularised_viscosity",
]

DENSE_PACKING = 0.64
"""Dense (random close) packing of spheres c_M (-) in the radial distribution, eq. 2.23."""

RADIAL_CLIP = 0.999
"""Largest c/c_M used in the radial distribution (-), so that g(c) ≤ g(0.999 c_M) ≈ 3000.

Monosized packings stay at c = 0.6 < c_M, so the clip is reached only by overshoots of the
transport; Fedors–Landel mixtures can pack above c_M (eq. 2.50) but the thesis uses the
collisional stress only in the two-phase, monosized model.
"""

LUN_DELTA = 1.0
"""Parameter δ of the collisional viscosity factor f_b, equal to one after Lun et al. (1984)."""

PRESSURE_FLOOR = 1e-6
"""Smallest solid pressure (Pa) used in the inertial number, so that I stays finite at p = 0."""


def radial_distribution(
    c: Any,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Lun radial distribution function g(c) = [1 − (c/c_M)^(1/3)]^(−1), thesis eq. 2.23.

    The ratio c/c_M is clipped to [0, ``clip``], so g stays finite (and real for a slightly
    negative c from the transport); below the clip g grows without bound as c → c_M.

    Args:
        c: solid volume fraction (-).
        dense_packing: dense packing c_M (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used (-), < 1.

    Returns:
        g(c) (-), ≥ 1.
    """
    ratio = xp.clip(c / dense_packing, 0.0, clip)
    return 1.0 / (1.0 - ratio ** (1.0 / 3.0))


def collisional_pressure_factor(
    c: Any,
    restitution: Any,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Jenkins–Savage pressure factor f_a(c, e) = 2 c² (1 + e) g(c), thesis eq. 2.22.

    Args:
        c: solid volume fraction (-).
        restitution: coefficient of restitution e (-).
        dense_packing: dense packing c_M of g(c) (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used in g(c) (-).

    Returns:
        f_a (-).
    """
    g = radial_distribution(c, dense_packing, xp=xp, clip=clip)
    return 2.0 * c**2 * (1.0 + restitution) * g


def collisional_viscosity_factor(
    c: Any,
    restitution: Any,
    delta: Any = LUN_DELTA,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Jenkins–Savage viscosity factor f_b = 2/(5√π) c² (2 + δ)(1 + e) g(c), thesis eq. 2.22.

    Args:
        c: solid volume fraction (-).
        restitution: coefficient of restitution e (-).
        delta: Lun's parameter δ (-).
        dense_packing: dense packing c_M of g(c) (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used in g(c) (-).

    Returns:
        f_b (-).
    """
    g = radial_distribution(c, dense_packing, xp=xp, clip=clip)
    return 2.0 / (5.0 * xp.sqrt(xp.pi)) * c**2 * (2.0 + delta) * (1.0 + restitution) * g


def shear_rate_tensor(grad_u: Any, xp: XP = NP) -> Any:
    """Shear-rate tensor γ̇_ij = ∂_j u_i + ∂_i u_j, thesis text below eq. 2.21.

    It is twice the strain-rate tensor D(u).

    Args:
        grad_u: velocity gradient ∂u_i/∂x_j (1/s): NumPy (..., d, d) or a UFL tensor.
        xp: array language, NP or UFL.

    Returns:
        γ̇_ij (1/s), same layout as ``grad_u``.
    """
    return grad_u + transpose(grad_u, xp)


def shear_rate(grad_u: Any, xp: XP = NP) -> Any:
    """Shear rate γ̇ = √(½ |(γ̇_ii)² − γ̇_ij γ̇_ji|), thesis text below eq. 2.24.

    The root of the second invariant of the shear-rate tensor. It equals |∂u_x/∂y| in simple
    shear and √(2 D:D) for an isochoric flow.

    Args:
        grad_u: velocity gradient ∂u_i/∂x_j (1/s): NumPy (..., d, d) or a UFL tensor.
        xp: array language, NP or UFL.

    Returns:
        γ̇ (1/s), ≥ 0; shape (...) for NumPy.
    """
    dim = dimension(grad_u, xp)
    rate = shear_rate_tensor(grad_u, xp)
    trace: Any = 0.0
    double_contraction: Any = 0.0
    for i in range(dim):
        trace = trace + tensor_component(rate, i, i, xp)
        for j in range(dim):
            double_contraction = double_contraction + (
                tensor_component(rate, i, j, xp) * tensor_component(rate, j, i, xp)
            )
    return xp.sqrt(0.5 * xp.abs(trace**2 - double_contraction))


def deviatoric_shear_rate(grad_u: Any, xp: XP = NP) -> Any:
    """Shear rate of the deviatoric part: γ̇_d = √(½ γ̇'_ij γ̇'_ij), γ̇' = γ̇ − (γ̇_kk/d) δ.

    Equal to :func:`shear_rate` in simple shear (|∂u_x/∂y|); zero in an isotropic expansion
    u = a x, where the thesis's invariant gives 2a; a in a uniaxial one (∂v/∂y = a), where the
    thesis's gives 0. ``physics.collisional_rate = "deviatoric"`` takes the granular temperature
    from it instead (README, rung 10: the thesis's invariant makes the unconfined expansion of a
    dense layer feed its own collisional pressure).

    Args:
        grad_u: velocity gradient ∂u_i/∂x_j (1/s): NumPy (..., d, d) or a UFL tensor.
        xp: array language, NP or UFL.

    Returns:
        γ̇_d (1/s), ≥ 0; shape (...) for NumPy.
    """
    dim = dimension(grad_u, xp)
    rate = shear_rate_tensor(grad_u, xp)
    trace: Any = 0.0
    for i in range(dim):
        trace = trace + tensor_component(rate, i, i, xp)
    total: Any = 0.0
    for i in range(dim):
        for j in range(dim):
            dev = tensor_component(rate, i, j, xp) - (trace / dim if i == j else 0.0)
            total = total + dev * dev
    return xp.sqrt(0.5 * total)


#: The shear rates the collisional temperature T = (d γ̇)² may take (``physics.collisional_rate``).
COLLISIONAL_RATES = ("thesis", "deviatoric")


def collisional_shear_rate(grad_u: Any, kind: str = "thesis", xp: XP = NP) -> Any:
    """The shear rate of the collisional closure, by ``kind`` (:data:`COLLISIONAL_RATES`).

    ``"thesis"``: :func:`shear_rate` (the text below eq. 2.24); ``"deviatoric"``:
    :func:`deviatoric_shear_rate`.
    """
    if kind == "thesis":
        return shear_rate(grad_u, xp)
    if kind == "deviatoric":
        return deviatoric_shear_rate(grad_u, xp)
    raise ValueError(f"physics.collisional_rate: must be one of {COLLISIONAL_RATES}, got {kind!r}")


def granular_temperature(shear_rate: Any, diameter: Any, xp: XP = NP) -> Any:
    """Granular temperature T = (d γ̇)², thesis eq. 2.24 (shear rate S = d γ̇ T^(−1/2) ≈ 1).

    Args:
        shear_rate: γ̇ (1/s).
        diameter: grain diameter d (m).
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        T (m²/s²).
    """
    return (diameter * shear_rate) ** 2


def collisional_pressure(
    c: Any,
    temperature: Any,
    grain_density: Any,
    restitution: Any,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Collisional pressure p_c = γ1 f_a(c, e) T, thesis eq. 2.21 with 2.22.

    Args:
        c: solid volume fraction (-).
        temperature: granular temperature T (m²/s²).
        grain_density: grain material density γ1 (kg/m³).
        restitution: coefficient of restitution e (-).
        dense_packing: dense packing c_M of g(c) (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used in g(c) (-).

    Returns:
        p_c (Pa).
    """
    f_a = collisional_pressure_factor(c, restitution, dense_packing, xp=xp, clip=clip)
    return grain_density * f_a * temperature


def collisional_viscosity(
    c: Any,
    temperature: Any,
    diameter: Any,
    grain_density: Any,
    restitution: Any,
    delta: Any = LUN_DELTA,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Collisional viscosity μ_c = γ1 d f_b(c, e) √T, thesis eq. 2.21 with 2.22.

    With T = (d γ̇)² it is Bagnold-like, μ_c ∝ γ1 d² γ̇.

    Args:
        c: solid volume fraction (-).
        temperature: granular temperature T (m²/s²), ≥ 0.
        diameter: grain diameter d (m).
        grain_density: grain material density γ1 (kg/m³).
        restitution: coefficient of restitution e (-).
        delta: Lun's parameter δ (-).
        dense_packing: dense packing c_M of g(c) (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used in g(c) (-).

    Returns:
        μ_c (Pa s).
    """
    f_b = collisional_viscosity_factor(c, restitution, delta, dense_packing, xp=xp, clip=clip)
    return grain_density * diameter * f_b * xp.sqrt(temperature)


def collisional_number(
    c: Any,
    shear_rate: Any,
    diameter: Any,
    restitution: Any,
    dt: Any,
    area: Any,
    dense_packing: Any = DENSE_PACKING,
    xp: XP = NP,
    *,
    clip: float = RADIAL_CLIP,
) -> Any:
    """Step number of the explicit collisional pressure, Θ = Δt d² f_a(c, e) γ̇ / (c Δx²).

    p_c = γ1 f_a d² γ̇² (eqs. 2.21–2.24) is taken from the last step's velocities. A shear
    perturbation δγ̇ changes it by 2 γ1 f_a d² γ̇ δγ̇, whose gradient over one step changes the
    velocity difference across a cell by about 2 Θ δγ̇ Δx: the explicit term feeds itself when
    Θ is above about 1, as an explicit diffusion with ν = d² f_a γ̇ / c does. Measured (FEM,
    set 1, a = 3, 7.14 mm, 2 ranks, from its state at t = 0.8 s): at Δt = 2.5 ms, Θ = 1.4–4.9
    in the bed row and the resting deposit's energy grows (kinetic energy 0.04 → 10 J/m by
    0.85 s); at Δt/2 (Θ ≤ 0.7) and Δt/4 it comes to rest. The same collapse at 1 cm cells
    (Δt = 2.5 ms) stays below 0.8 up to 0.6 s.

    Args:
        c: solid volume fraction (-).
        shear_rate: γ̇ (1/s).
        diameter: grain diameter d (m).
        restitution: coefficient of restitution e (-).
        dt: time step Δt (s).
        area: cell area Δx² (m²).
        dense_packing: dense packing c_M of g(c) (-).
        xp: array language, NP or UFL.
        clip: largest c/c_M used in g(c) (-).

    Returns:
        Θ (-), f_a/c = 2 c (1 + e) g(c) written without the division (finite at c = 0).
    """
    g = radial_distribution(c, dense_packing, xp=xp, clip=clip)
    return dt * diameter**2 * 2.0 * c * (1.0 + restitution) * g * shear_rate / area


def inertial_number(
    shear_rate: Any,
    pressure: Any,
    diameter: Any,
    grain_density: Any,
    xp: XP = NP,
    *,
    pressure_floor: float = PRESSURE_FLOOR,
) -> Any:
    """Inertial number I = d |γ̇| / √(p/ρs) of the μ(I) rheology (DESIGN.md §2).

    The pressure is floored at ``pressure_floor``: where the grains carry no pressure (p → 0)
    I becomes large and μ(I) tends to μs + Δμ, instead of 0/0.

    Args:
        shear_rate: γ̇ (1/s).
        pressure: solid pressure p (Pa).
        diameter: grain diameter d (m).
        grain_density: grain material density ρs (kg/m³).
        xp: array language, NP or UFL.
        pressure_floor: smallest pressure used (Pa), > 0.

    Returns:
        I (-).
    """
    p = xp.maximum(pressure, pressure_floor)
    return diameter * xp.abs(shear_rate) / xp.sqrt(p / grain_density)


def mu_of_i(inertial_number: Any, mu_s: Any, delta_mu: Any, i0: Any, xp: XP = NP) -> Any:
    """Friction coefficient μ(I) = μs + Δμ I/(I0 + I) (DESIGN.md §2).

    μ → μs as I → 0 (the thesis's constant friction tan φ when Δμ = 0) and μ → μs + Δμ as
    I → ∞.

    Args:
        inertial_number: I (-), ≥ 0.
        mu_s: static friction coefficient μs (-), e.g. tan φ.
        delta_mu: friction increase Δμ (-).
        i0: inertial number scale I0 (-), > 0.
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        μ (-).
    """
    return mu_s + delta_mu * inertial_number / (i0 + inertial_number)


def viscosity_floor(
    bulk_density: Any, diameter: Any, gravity: Any = STANDARD_GRAVITY, xp: XP = NP
) -> Any:
    """Grain-scale viscosity floor η_min = ρ √g d^(3/2) (DESIGN.md §3.1 item 3).

    With the bulk density ρ = c γ1 = 1500 kg/m³ and d = 3 mm it is about 0.77 Pa s; a floor of
    this size (and not 1e-3 Pa s) made the runout converge under mesh refinement.

    Args:
        bulk_density: bulk density of the packed grains ρ = c γ1 (kg/m³).
        diameter: grain diameter d (m).
        gravity: gravitational acceleration g (m/s²).
        xp: array language, NP or UFL.

    Returns:
        η_min (Pa s).
    """
    return bulk_density * xp.sqrt(gravity) * diameter * xp.sqrt(diameter)


def regularised_viscosity(
    friction: Any,
    pressure: Any,
    shear_rate: Any,
    eta_min: Any,
    eta_max: Any,
    regularisation: Any,
    xp: XP = NP,
) -> Any:
    """Frictional viscosity η = clip(μ p/|γ̇|_reg, η_min, η_max) (DESIGN.md §3.1 item 3).

    |γ̇|_reg = √(γ̇² + δ²) keeps the quotient finite in static zones; the clip bounds it below by
    a grain-scale floor (:func:`viscosity_floor`) and above by a cap. A negative pressure gives
    η_min.

    Args:
        friction: friction coefficient μ (-), tan φ or :func:`mu_of_i`.
        pressure: solid pressure p (Pa).
        shear_rate: γ̇ (1/s).
        eta_min: lower bound η_min (Pa s).
        eta_max: upper bound η_max (Pa s).
        xp: array language, NP or UFL.
        regularisation: δ (1/s), > 0.

    Returns:
        η (Pa s).
    """
    rate = xp.sqrt(shear_rate**2 + regularisation**2)
    return xp.clip(friction * pressure / rate, eta_min, eta_max)
