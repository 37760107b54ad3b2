"""One-line input guards for geometry and losses (kornia ``KORNIA_CHECK_*`` style).

Every guard raises :class:`GeometryInputError` (a ``ValueError``) whose message names the
argument and the problem, e.g. ``"K: expected shape (B, 3, 3), got (3, 3)"``.

The guards are always on: they cost nothing measurable next to a forward pass (``gfm predict``
at 640x192, one thread, medians of 3 x 20 calls: 28.7 ms with them against 28.4 ms without, the
repeats spanning 25-36 ms), and the service relies on them to answer bad geometry with a 4xx
instead of a NaN.

Example:
    >>> import torch
    >>> check_shape(torch.zeros(2, 3, 4, 5), ["B", "3", "H", "W"], "image")
    >>> try:
    ...     check_shape(torch.zeros(3, 4, 5), ["B", "3", "H", "W"], "image")
    ... except GeometryInputError as e:
    ...     print(e)
    image: expected shape (B, 3, H, W), got (3, 4, 5)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = [
    "GeometryInputError",
    "check_float",
    "check_intrinsics",
    "check_positive",
    "check_same_batch",
    "check_same_dtype",
    "check_shape",
    "check_unit_normal",
]

UNIT_NORMAL_TOL = 1e-3
"""Allowed deviation of ``|n|`` from 1 in :func:`check_unit_normal`."""


class GeometryInputError(ValueError):
    """Invalid input to a geometry or loss function (wrong shape, dtype or value)."""


def _fmt(dims: Sequence[object]) -> str:
    return "(" + ", ".join(str(d) for d in dims) + ")"


def check_shape(x: torch.Tensor, dims: Sequence[str], name: str) -> None:
    """Check that ``x`` is a tensor with exactly the given dimensions.

    Args:
        x: the tensor.
        dims: one entry per dimension: a string of digits must match exactly; any other
            string (``"B"``, ``"H"``, ``"W"``, ``"C"``) accepts any positive size.
        name: argument name used in the error message.

    Raises:
        GeometryInputError: if ``x`` is not a tensor, has another rank, or a size differs.
    """
    if not isinstance(x, torch.Tensor):
        raise GeometryInputError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    shape = tuple(x.shape)
    ok = len(shape) == len(dims) and all(
        (s == int(d)) if d.isdigit() else (s > 0) for s, d in zip(shape, dims)
    )
    if not ok:
        raise GeometryInputError(f"{name}: expected shape {_fmt(dims)}, got {_fmt(shape)}")


def check_float(x: torch.Tensor, name: str) -> None:
    """Check that ``x`` is a tensor with a floating-point dtype."""
    if not isinstance(x, torch.Tensor):
        raise GeometryInputError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise GeometryInputError(f"{name}: expected a floating-point dtype, got {x.dtype}")


def _check_finite(x: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        raise GeometryInputError(f"{name}: contains inf or NaN")


def check_positive(x: torch.Tensor, name: str) -> None:
    """Check that ``x`` is a finite floating tensor with every element ``> 0``."""
    check_float(x, name)
    _check_finite(x, name)
    if x.numel() and not bool((x > 0).all()):
        raise GeometryInputError(f"{name}: must be > 0, got min {float(x.detach().min()):.6g}")


def check_intrinsics(K: torch.Tensor, name: str = "K") -> None:
    """Check a batch of pinhole intrinsics.

    Requires shape ``(B, 3, 3)``, a floating dtype, finite values, ``fx = K[:, 0, 0] > 0``,
    ``fy = K[:, 1, 1] > 0`` and bottom row ``[0, 0, 1]``.
    """
    check_shape(K, ["B", "3", "3"], name)
    check_float(K, name)
    _check_finite(K, name)
    if not bool((K[:, 0, 0] > 0).all()):
        raise GeometryInputError(f"{name}: focal length fx = K[:, 0, 0] must be > 0")
    if not bool((K[:, 1, 1] > 0).all()):
        raise GeometryInputError(f"{name}: focal length fy = K[:, 1, 1] must be > 0")
    bottom = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if not bool((K[:, 2, :] == bottom).all()):
        raise GeometryInputError(f"{name}: bottom row must be [0, 0, 1]")


def check_unit_normal(n: torch.Tensor, name: str = "normal") -> None:
    """Check a batch of unit vectors: shape ``(B, 3)``, float, finite, ``||n|| = 1 +- 1e-3``."""
    check_shape(n, ["B", "3"], name)
    check_float(n, name)
    _check_finite(n, name)
    err = (n.detach().norm(dim=-1) - 1.0).abs().max()
    if float(err) > UNIT_NORMAL_TOL:
        raise GeometryInputError(
            f"{name}: must be unit length (tol {UNIT_NORMAL_TOL}), max | |n| - 1 | = {float(err):.3g}"
        )


def check_same_batch(*named: tuple[str, torch.Tensor]) -> None:
    """Check that all tensors share the same leading (batch) size.

    Args:
        named: ``(name, tensor)`` pairs.

    Example:
        >>> import torch
        >>> check_same_batch(("gamma", torch.zeros(2, 1, 4, 4)), ("K", torch.zeros(2, 3, 3)))
    """
    if not named:
        return
    sizes = {name: int(t.shape[0]) if t.dim() else -1 for name, t in named}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{k}={v}" for k, v in sizes.items())
        raise GeometryInputError(f"batch sizes differ: {listing}")


def check_same_dtype(*named: tuple[str, torch.Tensor]) -> None:
    """Check that tensors combined by matrix products share one dtype.

    Without it a float32 / float64 mix fails deep inside torch ("expected scalar type
    Double but found Float") with no argument named.

    Args:
        named: ``(name, tensor)`` pairs.

    Example:
        >>> import torch
        >>> try:
        ...     check_same_dtype(("gamma", torch.zeros(1)), ("K", torch.zeros(1, dtype=torch.float64)))
        ... except GeometryInputError as e:
        ...     print(e)
        dtypes differ: gamma=torch.float32, K=torch.float64 (convert them to one floating dtype)
    """
    if not named:
        return
    dtypes = {name: t.dtype for name, t in named}
    if len(set(dtypes.values())) > 1:
        listing = ", ".join(f"{k}={v}" for k, v in dtypes.items())
        raise GeometryInputError(f"dtypes differ: {listing} (convert them to one floating dtype)")
