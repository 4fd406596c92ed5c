"""Packing of binary mixtures: Fedors–Landel packing, kinetic sieving and the pressure switch.

Species 1 are the small grains and species 2 the large ones (thesis §2.4); d1/d2 ≤ 1 is their
size ratio and c the loose packing of monosized grains (0.6 for spheres). The solid pressure of
a species is non-zero only where the species is packed (eq. 2.28); :func:`small_packed` and
:func:`large_packed` give that condition as the thesis states it (eq. 2.54 and eq. 2.52), in
the form :meth:`~femgran.closures.xp.XP.where` takes (a boolean array for NumPy, a UFL
condition for UFL).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from femgran.closures.xp import NP, XP

__all__ = [
    "LOOSE_PACKING_SPHERES",
    "SIEVING_SIGMA",
    "APOLLONIAN_RATIO",
    "large_fraction",
    "optimal_large_fraction",
    "mixture_packing",
    "sieving_factor",
    "species_packing_limits",
    "interstitial_fill",
    "small_packed",
    "large_packed",
    "monodisperse_packing_limits",
]

LOOSE_PACKING_SPHERES = 0.6
"""Loose packing concentration c of monosized spheres (-), thesis text below eq. 2.50."""

SIEVING_SIGMA = 1.4
"""Kinetic-sieving constant σ of eq. 2.53 that matched the front speeds (thesis §5.2)."""

APOLLONIAN_RATIO = 2.0 / math.sqrt(3.0) - 1.0
"""Apollonian size ratio 2/√3 − 1 ≈ 0.1547 (thesis §2.4.2).

A small sphere of this relative size fits exactly in the hole between three tangent large
spheres; below it small grains sift spontaneously through a packing of large ones.
"""

_MASS_FLOOR = 1e-300


def large_fraction(c_small: Any, c_large: Any, xp: XP = NP) -> Any:
    """Fraction of large grains in the solids X2 = c2/(c1 + c2), thesis §2.4.1.

    Where there are no solids (c1 + c2 = 0) it returns 0, for which the mixture packing is the
    monosized one, as it is for X2 = 1.

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        xp: array language, NP or UFL.

    Returns:
        X2 (-).
    """
    return c_large / xp.maximum(c_small + c_large, _MASS_FLOOR)


def optimal_large_fraction(loose_packing: float = LOOSE_PACKING_SPHERES) -> float:
    """Large-grain fraction X2 = 1/(2 − c) where the Fedors–Landel packing peaks (eq. 2.50).

    For c = 0.6 this is X2 = 0.714, i.e. 28.6 % small grains, where the small spheres fill the
    voids of the large-sphere packing.

    Args:
        loose_packing: loose packing of monosized grains c (-).

    Returns:
        X2 at the maximum (-).
    """
    return 1.0 / (2.0 - loose_packing)


def mixture_packing(
    size_ratio: Any,
    x_large: Any,
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    xp: XP = NP,
) -> Any:
    """Fedors–Landel loose packing of a binary mixture c*(d1/d2, X2), thesis eq. 2.50.

    c* = (1 − √(d1/d2)) c (1 − c)(2 − c) X2 + c   for X2 ≤ 1/(2 − c),
    c* = (1 − √(d1/d2)) c (2 − c)(1 − X2) + c      for X2 > 1/(2 − c).

    It equals c at X2 = 0 and X2 = 1 and for d1 = d2, and is continuous at X2 = 1/(2 − c),
    where it peaks at c + (1 − √(d1/d2)) c (1 − c).

    Args:
        size_ratio: d1/d2, small over large diameter (-), in (0, 1].
        x_large: fraction of large grains in the solids X2 (-), see :func:`large_fraction`.
        loose_packing: loose packing of monosized grains c (-).
        xp: array language, NP or UFL.

    Returns:
        c* (-).
    """
    c = loose_packing
    gain = (1.0 - xp.sqrt(size_ratio)) * c * (2.0 - c)
    below = gain * (1.0 - c) * x_large + c
    above = gain * (1.0 - x_large) + c
    return xp.where(xp.le(x_large, 1.0 / (2.0 - c)), below, above)


def sieving_factor(
    c_small: Any,
    c_large: Any,
    size_ratio: Any,
    sigma: Any = SIEVING_SIGMA,
    xp: XP = NP,
) -> Any:
    """Kinetic-sieving factor η = exp(−σ c1 c2 (1 − d1/d2)), thesis eq. 2.53.

    η ≤ 1, and η = 1 when c1 = 0, c2 = 0 or d1 = d2: the mixture concentration below which the
    large grains also lose contact is η c*.

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        size_ratio: d1/d2 (-).
        sigma: empirical constant σ > 0 (-).
        xp: array language, NP or UFL.

    Returns:
        η (-).
    """
    return xp.exp(-sigma * c_small * c_large * (1.0 - size_ratio))


def species_packing_limits(
    c_small: Any,
    c_large: Any,
    size_ratio: Any,
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    sigma: Any = SIEVING_SIGMA,
    xp: XP = NP,
) -> tuple[Any, Any]:
    """Loose packing limits of the small and large species, thesis eq. 2.52.

    c1* = c* − c2 and c2* = η c* − c1, with c* of eq. 2.50 at the local X2 and η of eq. 2.53.
    With σ = 0 (η = 1) this is eq. 2.51, c_α* = c* − c_β.

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        sigma: kinetic-sieving constant σ (-).
        xp: array language, NP or UFL.

    Returns:
        (c1*, c2*) (-).
    """
    c_star = mixture_packing(
        size_ratio, large_fraction(c_small, c_large, xp=xp), loose_packing, xp=xp
    )
    eta = sieving_factor(c_small, c_large, size_ratio, sigma, xp=xp)
    return c_star - c_large, eta * c_star - c_small


def interstitial_fill(
    size_ratio: Any, loose_packing: Any = LOOSE_PACKING_SPHERES, xp: XP = NP
) -> Any:
    """Small-grain concentration (1 − √(d1/d2)) c (1 − c) that fills the voids of a large packing.

    Below it, when d1/d2 is under the Apollonian ratio and the large grains touch (c2 ≥ c),
    small grains percolate spontaneously (thesis §2.4.2, first branch of eq. 2.54).

    Args:
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        xp: array language, NP or UFL.

    Returns:
        The filling concentration of small grains (-).
    """
    c = loose_packing
    return (1.0 - xp.sqrt(size_ratio)) * c * (1.0 - c)


def small_packed(
    c_small: Any,
    c_large: Any,
    size_ratio: Any,
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    xp: XP = NP,
    *,
    sifting_ratio: Any = APOLLONIAN_RATIO,
) -> Any:
    """Condition under which the small grains carry a solid pressure, thesis eq. 2.54.

    p1 may be non-zero where

    - d1/d2 ≥ r_A and c1 ≥ c* − c2; or
    - d1/d2 < r_A and either c2 ≥ c and c1 ≥ (1 − √(d1/d2)) c (1 − c) (the voids of the
      touching large grains are filled), or c2 < c and c1 ≥ c* − c2;

    and p1 = 0 elsewhere. The thesis prints r_A as 0.15, the rounded Apollonian ratio
    2/√3 − 1 ≈ 0.1547 it defines in the text; the exact ratio is the default here.

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        xp: array language, NP or UFL.
        sifting_ratio: size ratio r_A below which small grains sift (-).

    Returns:
        The "packed" condition (boolean array for NumPy, UFL condition for UFL).
    """
    limit = small_packing_limit(c_small, c_large, size_ratio, loose_packing, xp,
                                sifting_ratio=sifting_ratio)
    return xp.ge(c_small, limit)


def large_packed(
    c_small: Any,
    c_large: Any,
    size_ratio: Any,
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    sigma: Any = SIEVING_SIGMA,
    xp: XP = NP,
) -> Any:
    """Condition under which the large grains carry a solid pressure, c2 ≥ c2*, thesis eq. 2.52.

    c2 ≥ η c* − c1 is c1 + c2 ≥ η c*: the large grains keep their contacts until the mixture
    concentration falls below η c* (eq. 2.28 with eq. 2.52).

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        sigma: kinetic-sieving constant σ (-).
        xp: array language, NP or UFL.

    Returns:
        The "packed" condition (boolean array for NumPy, UFL condition for UFL).
    """
    _, c_large_star = species_packing_limits(
        c_small, c_large, size_ratio, loose_packing, sigma, xp=xp
    )
    return xp.ge(c_large, c_large_star)


def monodisperse_packing_limits(
    concentrations: Sequence[Any],
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    xp: XP = NP,
) -> list[Any]:
    """Packing limits of N species of identical grains: c* = c, c_α* = c − Σ_{β≠α} c_β.

    This is eq. 2.51 generalised to N species of one size (d_α/d_β = 1, so η = 1 and c* = c);
    every species is packed exactly where Σ c_β ≥ c, so that splitting one species into
    identical ones leaves the switch unchanged (thesis §5.2.1).

    Args:
        concentrations: volume fractions c_α of the N species (-).
        loose_packing: loose packing of the grains c (-).
        xp: array language, NP or UFL (unused; kept for a uniform signature).

    Returns:
        The N limits c_α* (-), in the order of ``concentrations``.
    """
    total: Any = 0.0
    for c_alpha in concentrations:
        total = total + c_alpha
    return [loose_packing - (total - c_alpha) for c_alpha in concentrations]


def small_packing_limit(
    c_small: Any,
    c_large: Any,
    size_ratio: Any,
    loose_packing: Any = LOOSE_PACKING_SPHERES,
    xp: XP = NP,
    *,
    sifting_ratio: Any = APOLLONIAN_RATIO,
) -> Any:
    """Packing limit c1* of the small grains with the Apollonian sifting rule, thesis eq. 2.54.

    The limit whose attainment (c1 >= c1*) is :func:`small_packed`: the interstitial fill
    (1 − √(d1/d2)) c (1 − c) where d1/d2 < r_A and the large grains touch (c2 >= c), and the
    eq. 2.51/2.52 limit c* − c2 elsewhere.

    Args:
        c_small: volume fraction of small grains c1 (-).
        c_large: volume fraction of large grains c2 (-).
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        xp: array language, NP or UFL.
        sifting_ratio: size ratio r_A below which small grains sift (-).

    Returns:
        c1* (-).
    """
    c = loose_packing
    c_star = mixture_packing(
        size_ratio, large_fraction(c_small, c_large, xp=xp), loose_packing, xp=xp
    )
    sifting = xp.and_(xp.lt(size_ratio, sifting_ratio), xp.ge(c_large, c))
    return xp.where(sifting, interstitial_fill(size_ratio, c, xp=xp), c_star - c_large)


def peak_mixture_packing(size_ratio: Any, loose_packing: Any = LOOSE_PACKING_SPHERES,
                         xp: XP = NP) -> Any:
    """Largest Fedors–Landel packing over all compositions, c + (1 − √(d1/d2)) c (1 − c) (2.50).

    Args:
        size_ratio: d1/d2 (-).
        loose_packing: loose packing of monosized grains c (-).
        xp: array language, NP or UFL.

    Returns:
        max over X2 of c*(d1/d2, X2) (-), reached at X2 = 1/(2 − c).
    """
    return loose_packing + interstitial_fill(size_ratio, loose_packing, xp=xp)
