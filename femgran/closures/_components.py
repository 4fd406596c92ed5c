"""Component access shared by the closures that take vectors and velocity gradients.

The formulas are written once on components; these helpers say how to read a component in each
array language. NumPy arrays carry the vector or tensor indices last, shape ``(..., d)`` for a
vector and ``(..., d, d)`` for a gradient, so that a field of points is an array of any leading
shape. UFL vectors and tensors carry them as their ``ufl_shape``. A gradient component
``grad[i, j]`` is ∂u_i/∂x_j, as ``ufl.grad`` returns it.
"""

from __future__ import annotations

from typing import Any

from femgran.closures.xp import XP


def dimension(value: Any, xp: XP) -> int:
    """Return the size of the last index of a vector or tensor ``value``."""
    shape = value.ufl_shape if xp.name == "ufl" else value.shape
    if len(shape) == 0:
        raise ValueError("expected a vector or tensor, got a scalar")
    return int(shape[-1])


def vector_component(vector: Any, i: int, xp: XP) -> Any:
    """Return component ``i`` of a vector (NumPy: last axis; UFL: ``vector[i]``)."""
    return vector[i] if xp.name == "ufl" else vector[..., i]


def tensor_component(tensor: Any, i: int, j: int, xp: XP) -> Any:
    """Return component ``(i, j)`` of a rank-2 tensor (NumPy: last two axes)."""
    return tensor[i, j] if xp.name == "ufl" else tensor[..., i, j]


def transpose(tensor: Any, xp: XP) -> Any:
    """Return the transpose of a rank-2 tensor (NumPy: swap the last two axes)."""
    return tensor.T if xp.name == "ufl" else tensor.swapaxes(-1, -2)
