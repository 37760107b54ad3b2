"""Probabilistic road mask (training only, detached): normal agreement times a spatial prior.

``M_road = p_angle * g`` (paper section 3.3 and supplement; METHOD.md "Road mask").
"""

from __future__ import annotations

import math

import torch

from models import geometry
from models.checks import GeometryInputError, check_intrinsics, check_shape, check_unit_normal
from models.road_region import PRIOR_ROAD_REGION, RoadRegion

__all__ = ["angle_probability", "road_mask", "spatial_prior"]


def spatial_prior(
    height: int,
    width: int,
    *,
    sigma_u_frac: float = 0.25,
    sigma_v_frac: float = 0.15,
    region: RoadRegion = PRIOR_ROAD_REGION,
    device: torch.device | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Gaussian road prior times a lower trapezoid region of interest.

    The Gaussian is centred at ``u = W / 2``, ``v = 0.75 H`` (a quarter of the height above
    the bottom edge) with standard deviations ``sigma_u_frac * W`` and ``sigma_v_frac * H``
    and a maximum of 1, times the lower trapezoid ``region`` (by default
    :data:`models.road_region.PRIOR_ROAD_REGION`: the lower half of the image, 0.4 W wide at
    its top edge and the whole bottom row).

    Args:
        height: image height H (px).
        width: image width W (px).
        sigma_u_frac: horizontal standard deviation as a fraction of W.
        sigma_v_frac: vertical standard deviation as a fraction of H.
        region: the trapezoid the prior is zero outside.
        device: device of the result.
        dtype: dtype of the result.

    Returns:
        ``(1, 1, H, W)`` prior in ``[0, 1]``, 1 at the Gaussian centre.

    Convention:
        Pixel centres at integer coordinates; ``v`` grows downwards.

    Example:
        >>> spatial_prior(32, 64).shape
        torch.Size([1, 1, 32, 64])
    """
    if not (sigma_u_frac > 0 and sigma_v_frac > 0):
        raise GeometryInputError(f"spatial_prior: sigmas must be > 0, got {sigma_u_frac}, {sigma_v_frac}")
    roi_np = region.mask(height, width)
    grid = geometry.pixel_grid(height, width, device=device, dtype=dtype)
    u, v = grid[:, 0:1], grid[:, 1:2]
    cu, cv = width / 2, 0.75 * height
    gauss = torch.exp(-((u - cu) ** 2) / (2 * (sigma_u_frac * width) ** 2) - (v - cv) ** 2 / (2 * (sigma_v_frac * height) ** 2))
    gauss = gauss / gauss.max()
    roi = torch.from_numpy(roi_np).to(device=device)[None, None]  # 1 x 1 x H x W
    return gauss * roi.to(dtype)


def angle_probability(cos_angle: torch.Tensor, tol_deg: float) -> torch.Tensor:
    """Soft ramp ``clamp((|cos| - cos tol) / (1 - cos tol), 0, 1)``: 1 for parallel normals,
    0 at or beyond ``tol_deg`` (the paper's printed ramp is not a probability).

    Example:
        >>> angle_probability(torch.tensor([1.0, 0.0]), 10.0)
        tensor([1., 0.])
    """
    if not 0 < tol_deg < 90:
        raise GeometryInputError(f"tol_deg: must be in (0, 90), got {tol_deg}")
    cos_tol = math.cos(math.radians(tol_deg))
    return ((cos_angle.abs() - cos_tol) / (1 - cos_tol)).clamp(0, 1)


def road_mask(
    depth: torch.Tensor,
    K: torch.Tensor,
    normal_pred: torch.Tensor,
    tol_deg: float = 15.0,
    *,
    sigma_u_frac: float = 0.25,
    sigma_v_frac: float = 0.15,
    spacing: int = 1,
) -> torch.Tensor:
    """Probabilistic road mask ``M_road = p_angle * g`` (no gradient).

    Local normals come from the detached depth (:func:`models.geometry.local_normals`,
    centred differences, reflection padding, oriented to agree with ``normal_pred``);
    ``p_angle`` is :func:`angle_probability` of their cosine with ``normal_pred``; ``g`` is
    :func:`spatial_prior`.

    Args:
        depth: ``(B, 1, H, W)`` z-depth (m); detached here.
        K: ``(B, 3, 3)`` intrinsics (px).
        normal_pred: ``(B, 3)`` predicted unit up normal; detached here.
        tol_deg: tolerance angle (degrees) at which ``p_angle`` reaches 0.
        sigma_u_frac: horizontal Gaussian spread as a fraction of W.
        sigma_v_frac: vertical Gaussian spread as a fraction of H.
        spacing: finite-difference half-width D (px).

    Returns:
        ``(B, 1, H, W)`` mask in ``[0, 1]``, detached; 0 on the outermost ``spacing`` rows
        and columns (degenerate stencil).

    Example:
        >>> K = torch.tensor([[[50.0, 0.0, 32.0], [0.0, 50.0, 16.0], [0.0, 0.0, 1.0]]])
        >>> road_mask(torch.ones(1, 1, 32, 64), K, torch.tensor([[0.0, -1.0, 0.0]])).shape
        torch.Size([1, 1, 32, 64])
    """
    check_shape(depth, ["B", "1", "H", "W"], "depth")
    check_intrinsics(K)
    check_unit_normal(normal_pred, "normal_pred")
    depth, normal_pred = depth.detach(), normal_pred.detach().to(depth.dtype)
    with torch.no_grad():
        local = geometry.local_normals(depth, K, spacing=spacing, up=normal_pred)
        cos = torch.einsum("bc,bchw->bhw", normal_pred, local).unsqueeze(1)
        prior = spatial_prior(depth.shape[-2], depth.shape[-1], sigma_u_frac=sigma_u_frac,
                              sigma_v_frac=sigma_v_frac, device=depth.device, dtype=depth.dtype)
        return angle_probability(cos, tol_deg) * prior
