"""k–ε closure of the fluid with drag-work production, thesis eqs. 2.44–2.46.

    μT = ρ0 c_μ k²/ε                                                        (2.44)
    S_k = P + W − ρ0 ε                                                      (2.45)
    S_ε = c1ε (ε/k)(P + W) − c2ε ρ0 ε²/k                                    (2.46)

with the shear production P = μT (∂_j u_i + ∂_i u_j) ∂_j u_i, the drag work
W = Σ_β K_β |u0 − u_β|² (:func:`femgran.closures.drag.drag_work`) and the partial density of
the fluid ρ0 = c0 γ0. The walls impose k = 0 and ε = 0 (thesis §3.2), so every quotient by k
or ε is guarded. The sources are returned split for a linearised (Patankar) treatment,
S = production − coefficient × unknown.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from femgran.closures._components import dimension, tensor_component
from femgran.closures.xp import NP, XP

__all__ = [
    "KEpsilonConstants",
    "STANDARD_K_EPSILON",
    "K_FLOOR",
    "EPSILON_FLOOR",
    "LinearisedSource",
    "eddy_viscosity",
    "shear_production",
    "k_source",
    "epsilon_source",
]

K_FLOOR = 1e-12
"""Smallest turbulent kinetic energy k (m²/s²) used as a divisor in the ε/k ratios."""

EPSILON_FLOOR = 1e-12
"""Smallest dissipation rate ε (m²/s³) used as a divisor in μT = ρ0 c_μ k²/ε."""


@dataclass(frozen=True)
class KEpsilonConstants:
    """Constants of the standard k–ε model, thesis text below eq. 2.46 (Rodi 1983).

    Attributes:
        c_mu: eddy-viscosity constant c_μ (-).
        c1_eps: production constant of the ε equation c1ε (-).
        c2_eps: destruction constant of the ε equation c2ε (-).
        sigma_k: turbulent Prandtl number of k, σk (-).
        sigma_eps: turbulent Prandtl number of ε, σε (-).
    """

    c_mu: float = 0.09
    c1_eps: float = 1.44
    c2_eps: float = 1.92
    sigma_k: float = 1.0
    sigma_eps: float = 1.3


STANDARD_K_EPSILON = KEpsilonConstants()
"""The standard constants the thesis uses."""


@dataclass(frozen=True)
class LinearisedSource:
    """A source S(φ) = production − coefficient · φ of a transport equation for φ.

    Attributes:
        production: the explicit, non-negative part (W/m³ for k, W m⁻³ s⁻¹ for ε).
        coefficient: the coefficient of the unknown in the destruction part (kg m⁻³ s⁻¹),
            ≥ 0, so that an implicit treatment keeps the unknown non-negative.
    """

    production: Any
    coefficient: Any

    def destruction(self, unknown: Any) -> Any:
        """Return the destruction part coefficient · φ for the unknown ``unknown``."""
        return self.coefficient * unknown

    def value(self, unknown: Any) -> Any:
        """Return the whole source production − coefficient · φ."""
        return self.production - self.coefficient * unknown


def eddy_viscosity(
    partial_density: Any,
    k: Any,
    epsilon: Any,
    constants: KEpsilonConstants = STANDARD_K_EPSILON,
    xp: XP = NP,
    *,
    epsilon_floor: float = EPSILON_FLOOR,
) -> Any:
    """Eddy viscosity μT = ρ0 c_μ k²/max(ε, ε_floor), thesis eq. 2.44.

    At walls, where k = ε = 0, it is exactly 0 (no 0/0); a negative k from the transport is
    treated as 0.

    Args:
        partial_density: partial density of the fluid ρ0 = c0 γ0 (kg/m³).
        k: turbulent kinetic energy (m²/s²).
        epsilon: dissipation rate ε (m²/s³).
        constants: k–ε constants.
        xp: array language, NP or UFL.
        epsilon_floor: smallest ε used as a divisor (m²/s³), > 0.

    Returns:
        μT (Pa s).
    """
    k_pos = xp.maximum(k, 0.0)
    return partial_density * constants.c_mu * k_pos**2 / xp.maximum(epsilon, epsilon_floor)


def shear_production(eddy_viscosity: Any, grad_u: Any, xp: XP = NP) -> Any:
    """Shear production P = μT (∂_j u_i + ∂_i u_j) ∂_j u_i, thesis eqs. 2.45–2.46.

    Args:
        eddy_viscosity: μT (Pa s).
        grad_u: fluid velocity gradient ∂u_i/∂x_j (1/s): NumPy (..., d, d) or a UFL tensor.
        xp: array language, NP or UFL.

    Returns:
        P (W/m³), ≥ 0.
    """
    dim = dimension(grad_u, xp)
    total: Any = 0.0
    for i in range(dim):
        for j in range(dim):
            g_ij = tensor_component(grad_u, i, j, xp)
            total = total + (g_ij + tensor_component(grad_u, j, i, xp)) * g_ij
    return eddy_viscosity * total


def k_source(
    partial_density: Any,
    k: Any,
    epsilon: Any,
    shear_production: Any,
    drag_work: Any,
    xp: XP = NP,
    *,
    k_floor: float = K_FLOOR,
) -> LinearisedSource:
    """Source of the k equation, P + W − ρ0 ε, thesis eq. 2.45, split for linearisation.

    The destruction ρ0 ε is written (ρ0 ε/k) k, with k floored at ``k_floor`` in the divisor;
    where k ≥ k_floor the split is exact.

    Args:
        partial_density: partial density of the fluid ρ0 = c0 γ0 (kg/m³).
        k: turbulent kinetic energy (m²/s²).
        epsilon: dissipation rate ε (m²/s³).
        shear_production: P (W/m³), see :func:`shear_production`.
        drag_work: W = Σ K_β |u0 − u_β|² (W/m³).
        xp: array language, NP or UFL.
        k_floor: smallest k used as a divisor (m²/s²), > 0.

    Returns:
        production P + W and coefficient ρ0 ε/k of k.
    """
    eps_pos = xp.maximum(epsilon, 0.0)
    return LinearisedSource(
        production=shear_production + drag_work,
        coefficient=partial_density * eps_pos / xp.maximum(k, k_floor),
    )


def epsilon_source(
    partial_density: Any,
    k: Any,
    epsilon: Any,
    shear_production: Any,
    drag_work: Any,
    constants: KEpsilonConstants = STANDARD_K_EPSILON,
    xp: XP = NP,
    *,
    k_floor: float = K_FLOOR,
) -> LinearisedSource:
    """Source of the ε equation, c1ε (ε/k)(P + W) − c2ε ρ0 ε²/k, thesis eq. 2.46, split.

    The destruction c2ε ρ0 ε²/k is written (c2ε ρ0 ε/k) ε; every ε/k has k floored at
    ``k_floor``, so both parts vanish where k = ε = 0.

    Args:
        partial_density: partial density of the fluid ρ0 = c0 γ0 (kg/m³).
        k: turbulent kinetic energy (m²/s²).
        epsilon: dissipation rate ε (m²/s³).
        shear_production: P (W/m³), see :func:`shear_production`.
        drag_work: W = Σ K_β |u0 − u_β|² (W/m³).
        constants: k–ε constants.
        xp: array language, NP or UFL.
        k_floor: smallest k used as a divisor (m²/s²), > 0.

    Returns:
        production c1ε (ε/k)(P + W) and coefficient c2ε ρ0 ε/k of ε.
    """
    rate = xp.maximum(epsilon, 0.0) / xp.maximum(k, k_floor)
    return LinearisedSource(
        production=constants.c1_eps * rate * (shear_production + drag_work),
        coefficient=constants.c2_eps * partial_density * rate,
    )
