"""Signed log-space mapping between the network's sigmoid output and gamma (paper eq. 2-4).

The decoder ends in a sigmoid ``s in [0, 1]``. It is mapped linearly between the
log-space images of the range endpoints and then inverted back to gamma:

    g~ = sign(g) log(1 + alpha |g|)                       (signed_log)
    g~(s) = g~(gamma_min) + (g~(gamma_max) - g~(gamma_min)) s
    g = sign(g~) (exp|g~| - 1) / alpha                    (signed_log_inv)

The log space spends more of the sigmoid's range near gamma = 0 (the road), which is
where precision matters; the paper's ablation finds that a linear map diverges.

Convention:
    gamma = h / d, dimensionless: 0 on the road plane, > 0 above it, < 0 below it
    (potholes). See ``docs/METHOD.md``.

Example:
    >>> import torch
    >>> s = torch.tensor([0.0, 1.0])
    >>> gamma_from_sigmoid(s, KITTI_RANGE)
    tensor([-0.1000,  5.0000])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from models.checks import GeometryInputError

__all__ = [
    "DEFAULT_ALPHA",
    "KITTI_RANGE",
    "LOW_PITCHED_RANGE",
    "GammaRange",
    "gamma_from_sigmoid",
    "sigmoid_from_gamma",
    "signed_log",
    "signed_log_inv",
]

DEFAULT_ALPHA = 0.5
"""The paper's non-linearity ``alpha`` (supplement, implementation details)."""


@dataclass(frozen=True)
class GammaRange:
    """Closed interval ``[min, max]`` of gamma values the network can output.

    Args:
        min: lowest gamma (``s = 0``), finite.
        max: highest gamma (``s = 1``), finite, ``> min``.

    Raises:
        GeometryInputError: if an endpoint is not finite or ``min >= max``.
    """

    min: float
    max: float

    def __post_init__(self) -> None:
        for name in ("min", "max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise GeometryInputError(f"GammaRange.{name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise GeometryInputError(f"GammaRange.{name}: must be finite, got {value}")
        if not self.min < self.max:
            raise GeometryInputError(
                f"GammaRange: min must be < max, got min={self.min}, max={self.max}"
            )


KITTI_RANGE = GammaRange(-0.1, 5.0)
"""Range for KITTI-like cameras (high, level mounting)."""

LOW_PITCHED_RANGE = GammaRange(-0.5, 2.0)
"""Range for RSRD-like cameras (low and pitched towards the road)."""


def _check_alpha(alpha: float) -> None:
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha > 0):
        raise GeometryInputError(f"alpha: must be a finite number > 0, got {alpha!r}")


def _signed_log_scalar(g: float, alpha: float) -> float:
    return math.copysign(math.log1p(alpha * abs(g)), g)


def signed_log(gamma: torch.Tensor, alpha: float = DEFAULT_ALPHA) -> torch.Tensor:
    """Signed log transform ``sign(g) log(1 + alpha |g|)``, elementwise.

    Its derivative is ``alpha / (1 + alpha |g|)`` everywhere, including ``g = 0``.

    Args:
        gamma: any shape, float.
        alpha: non-linearity, ``> 0``.

    Return:
        tensor of the same shape.

    Example:
        >>> signed_log(torch.tensor([-2.0, 0.0, 2.0]), 0.5)
        tensor([-0.6931,  0.0000,  0.6931])
    """
    _check_alpha(alpha)
    pos = gamma.clamp(min=0)
    neg = pos - gamma  # = max(-g, 0); at g = 0 only ``pos`` carries the gradient
    return torch.log1p(alpha * pos) - torch.log1p(alpha * neg)


def signed_log_inv(gamma_log: torch.Tensor, alpha: float = DEFAULT_ALPHA) -> torch.Tensor:
    """Inverse of :func:`signed_log`: ``sign(x) (exp|x| - 1) / alpha``, elementwise.

    Written as a difference of two one-sided branches so the gradient at ``x = 0`` is
    ``1 / alpha`` rather than the zero that ``sign`` would give.

    Args:
        gamma_log: any shape, float.
        alpha: non-linearity, ``> 0``.

    Return:
        tensor of the same shape.
    """
    _check_alpha(alpha)
    pos = gamma_log.clamp(min=0)
    neg = pos - gamma_log  # = max(-x, 0); at x = 0 only ``pos`` carries the gradient
    return (torch.expm1(pos) - torch.expm1(neg)) / alpha


def gamma_from_sigmoid(
    s: torch.Tensor, gamma_range: GammaRange = KITTI_RANGE, alpha: float = DEFAULT_ALPHA
) -> torch.Tensor:
    """Map sigmoid outputs ``s in [0, 1]`` to gamma in ``[gamma_range.min, gamma_range.max]``.

    Monotone increasing; ``s = 0`` gives ``min`` and ``s = 1`` gives ``max``.

    Args:
        s: any shape, typically ``(B, 1, H, W)``, values in ``[0, 1]``.
        gamma_range: output interval.
        alpha: non-linearity, ``> 0``.

    Return:
        gamma, same shape as ``s``.
    """
    _check_alpha(alpha)
    lo = _signed_log_scalar(gamma_range.min, alpha)
    hi = _signed_log_scalar(gamma_range.max, alpha)
    return signed_log_inv(lo + (hi - lo) * s, alpha)


def sigmoid_from_gamma(
    gamma: torch.Tensor, gamma_range: GammaRange = KITTI_RANGE, alpha: float = DEFAULT_ALPHA
) -> torch.Tensor:
    """Inverse of :func:`gamma_from_sigmoid`; gamma outside the range gives ``s`` outside ``[0, 1]``.

    Args:
        gamma: any shape.
        gamma_range: the interval used by the network.
        alpha: non-linearity, ``> 0``.

    Return:
        ``s``, same shape as ``gamma`` (not clamped).
    """
    _check_alpha(alpha)
    lo = _signed_log_scalar(gamma_range.min, alpha)
    hi = _signed_log_scalar(gamma_range.max, alpha)
    return (signed_log(gamma, alpha) - lo) / (hi - lo)
