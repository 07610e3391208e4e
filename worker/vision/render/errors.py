"""Errors raised by the ray-cast renderer."""

from __future__ import annotations


class RenderError(ValueError):
    """Bad input handed to the renderer (shape, dtype, value or index range)."""


class RenderShapeError(RenderError):
    """An array handed to the renderer has the wrong shape."""


def expect_shape(name: str, actual: tuple[int, ...], expected: str) -> RenderShapeError:
    """Build the shape error for ``name`` naming the actual and expected shapes."""
    return RenderShapeError(f"{name}: expected shape {expected}, got {tuple(actual)}")
