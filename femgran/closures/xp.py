"""A tiny math shim so that every closure is written once for NumPy arrays and UFL expressions.

A closure takes its fields and parameters plus ``xp``, one of :data:`NP` or :data:`UFL`, and uses
only the operations below. The NumPy side works elementwise on arrays (or Python floats); the UFL
side builds expressions that DOLFINx can assemble or interpolate.

Example:
    >>> from femgran.closures.xp import NP
    >>> float(NP.where(NP.ge(2.0, 1.0), 3.0, 4.0))
    3.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["XP", "NP", "UFL", "get"]


@dataclass(frozen=True)
class XP:
    """The operations a closure may use, bound to one array language.

    Attributes:
        name: ``"numpy"`` or ``"ufl"``.
        sqrt, exp, log, log10, abs: elementwise functions.
        maximum, minimum: elementwise binary max/min.
        where: ``where(cond, a, b)``, elementwise choice.
        eq, ge, gt, le, lt: comparisons producing a condition for :meth:`where`.
        and_, or_: conditions combined.
        pi: the number π.
    """

    name: str
    sqrt: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    log10: Callable[[Any], Any]
    abs: Callable[[Any], Any]
    maximum: Callable[[Any, Any], Any]
    minimum: Callable[[Any, Any], Any]
    where: Callable[[Any, Any, Any], Any]
    eq: Callable[[Any, Any], Any]
    ge: Callable[[Any, Any], Any]
    gt: Callable[[Any, Any], Any]
    le: Callable[[Any, Any], Any]
    lt: Callable[[Any, Any], Any]
    and_: Callable[[Any, Any], Any]
    or_: Callable[[Any, Any], Any]
    pi: float = math.pi

    def clip(self, x: Any, lo: Any, hi: Any) -> Any:
        """Clip ``x`` to ``[lo, hi]`` elementwise."""
        return self.minimum(self.maximum(x, lo), hi)


def _np_where(cond: Any, a: Any, b: Any) -> Any:
    out = np.where(cond, a, b)
    return out.item() if out.ndim == 0 else out


NP = XP(
    name="numpy",
    sqrt=np.sqrt,
    exp=np.exp,
    log=np.log,
    log10=np.log10,
    abs=np.abs,
    maximum=np.maximum,
    minimum=np.minimum,
    where=_np_where,
    eq=np.equal,
    ge=np.greater_equal,
    gt=np.greater,
    le=np.less_equal,
    lt=np.less,
    and_=np.logical_and,
    or_=np.logical_or,
)


def _make_ufl() -> XP:
    import ufl
    from ufl.algebra import Abs

    ln10 = math.log(10.0)

    def ufl_abs(x: Any) -> Any:
        # UFL's Abs(Abs(a)) returns the inner Abs and then re-runs __init__ on it with itself as
        # operand, a cyclic expression that recurses without end; |·| is idempotent, skip it.
        return x if isinstance(x, Abs) else abs(x)

    return XP(
        name="ufl",
        sqrt=ufl.sqrt,
        exp=ufl.exp,
        log=ufl.ln,
        log10=lambda x: ufl.ln(x) / ln10,
        abs=ufl_abs,
        maximum=ufl.max_value,
        minimum=ufl.min_value,
        where=ufl.conditional,
        eq=ufl.eq,
        ge=ufl.ge,
        gt=ufl.gt,
        le=ufl.le,
        lt=ufl.lt,
        and_=ufl.And,
        or_=ufl.Or,
    )


class _LazyUFL:
    """Builds the UFL shim on first use so that NumPy-only users never import UFL."""

    _xp: XP | None = None

    def __getattr__(self, item: str) -> Any:
        if _LazyUFL._xp is None:
            _LazyUFL._xp = _make_ufl()
        return getattr(_LazyUFL._xp, item)


UFL: XP = _LazyUFL()  # type: ignore[assignment]


def get(name: str) -> XP:
    """Return the shim called ``name`` (``"numpy"`` or ``"ufl"``)."""
    if name == "numpy":
        return NP
    if name == "ufl":
        return UFL
    raise ValueError(f"xp: unknown array language {name!r}, expected 'numpy' or 'ufl'")
