"""Backward warping of a source frame into the target view.

Three syntheses (METHOD.md "Two-view geometry"):
    - depth path: ``Ihat_d(p) = I_s(proj(K_s (R d r(p) + t)))``;
    - homography + residual parallax path: ``Ihat_f(p) = I_s(H (p + u_res(p)))`` with a
      single bilinear resampling (``I_s^w`` is never materialised);
    - road homography only: ``I_s^w(p) = I_s(H p)``.

Convention:
    Pixel centres at integer coordinates, so ``grid_sample(align_corners=True)`` with
    ``x_n = 2 u / (W - 1) - 1``; samples outside the source are zero and flagged invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from models import geometry
from models.checks import GeometryInputError, check_float, check_shape

_EDGE_TOLERANCE_PX = 1e-3
"""Samples within this distance (px) outside the source's outermost pixel centres count as inside:
float32 inverses of K put exact edge samples at u = -5e-7 on some CPUs."""

__all__ = ["Warped", "sample", "warp_depth_path", "warp_homography_path", "warp_with_homography"]

_MIN_SOURCE_DEPTH = 1e-3
"""Source z-depth (m) below which a depth-path sample counts as behind the camera."""


@dataclass(frozen=True)
class Warped:
    """A synthesized view.

    Attributes:
        image: ``(B, C, H, W)`` the source resampled at the target pixels.
        valid: ``(B, 1, H, W)`` bool, True where the sample lies inside the source image
            (and, for the depth path, in front of the source camera).
    """

    image: torch.Tensor
    valid: torch.Tensor


def sample(image: torch.Tensor, pixel_coords: torch.Tensor) -> Warped:
    """Bilinearly sample ``image`` at per-pixel source coordinates.

    Args:
        image: ``(B, C, H_s, W_s)`` source image.
        pixel_coords: ``(B, 2, H, W)`` source pixel ``(u, v)`` for every target pixel.

    Returns:
        :class:`Warped` of size ``H x W``; zeros and ``valid = False`` outside
        ``[0, W_s - 1] x [0, H_s - 1]`` or for non-finite coordinates.

    Example:
        >>> sample(torch.rand(1, 3, 8, 10), torch.zeros(1, 2, 4, 5)).image.shape
        torch.Size([1, 3, 4, 5])
    """
    check_shape(image, ["B", "C", "H", "W"], "image")
    check_float(image, "image")
    check_shape(pixel_coords, ["B", "2", "H", "W"], "pixel_coords")
    if image.shape[0] != pixel_coords.shape[0]:
        raise GeometryInputError(f"image, pixel_coords: batch sizes differ {image.shape[0]} vs {pixel_coords.shape[0]}")
    h_s, w_s = image.shape[-2:]
    u, v = pixel_coords[:, 0:1], pixel_coords[:, 1:2]
    # a sample a rounding error outside the edge (u = -5e-7 from K^-1 K) is the edge pixel
    eps = _EDGE_TOLERANCE_PX
    valid = (u >= -eps) & (u <= w_s - 1 + eps) & (v >= -eps) & (v <= h_s - 1 + eps)  # False for NaN too
    scale = torch.tensor([2.0 / max(w_s - 1, 1), 2.0 / max(h_s - 1, 1)], dtype=pixel_coords.dtype,
                         device=pixel_coords.device).view(1, 2, 1, 1)
    grid = pixel_coords * scale - 1.0
    # far-away (or non-finite) samples are only zero padding; bound them so grid_sample stays safe
    grid = torch.nan_to_num(grid, nan=-2.0, posinf=2.0, neginf=-2.0).clamp(-2.0, 2.0)
    warped = F.grid_sample(image, grid.permute(0, 2, 3, 1).to(image.dtype), mode="bilinear",
                           padding_mode="zeros", align_corners=True)
    return Warped(image=warped, valid=valid)


def warp_depth_path(
    image_s: torch.Tensor, depth: torch.Tensor, K_t: torch.Tensor, K_s: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> Warped:
    """Depth-based synthesis ``Ihat_d(p) = I_s(proj(K_s (R d r(p) + t)))`` (Monodepth2).

    Args:
        image_s: ``(B, C, H_s, W_s)`` source image.
        depth: ``(B, 1, H, W)`` target z-depth (m).
        K_t: ``(B, 3, 3)`` target intrinsics, K_s: source intrinsics (px).
        R: ``(B, 3, 3)``, t: ``(B, 3)`` pose target -> source, ``P_s = R P_t + t`` (m).

    Returns:
        :class:`Warped` at the target size; invalid where the point falls outside the source
        or less than 1 mm in front of the source camera.

    Example:
        >>> K = torch.tensor([[[20.0, 0.0, 5.0], [0.0, 20.0, 4.0], [0.0, 0.0, 1.0]]])
        >>> out = warp_depth_path(torch.rand(1, 3, 8, 10), torch.ones(1, 1, 8, 10), K, K,
        ...                       torch.eye(3)[None], torch.zeros(1, 3))
        >>> out.image.shape, out.valid.shape
        (torch.Size([1, 3, 8, 10]), torch.Size([1, 1, 8, 10]))
    """
    points = geometry.backproject(depth, K_t)
    points_s = torch.einsum("bij,bjhw->bihw", R, points) + t.view(-1, 3, 1, 1)  # R P + t
    warped = sample(image_s, geometry.project_points(points_s, K_s))
    return Warped(image=warped.image, valid=warped.valid & (points_s[:, 2:3] > _MIN_SOURCE_DEPTH))


def _target_pixels(like: torch.Tensor, height: int, width: int) -> torch.Tensor:
    return geometry.pixel_grid(height, width, device=like.device, dtype=like.dtype)[:, :2]


def warp_with_homography(image_s: torch.Tensor, homography: torch.Tensor, size: tuple[int, int] | None = None) -> Warped:
    """Road-plane synthesis ``I_s^w(p) = I_s(H p)``.

    Args:
        image_s: ``(B, C, H_s, W_s)`` source image.
        homography: ``(B, 3, 3)`` target pixel -> source pixel (:func:`models.geometry.road_homography`).
        size: target ``(H, W)``; defaults to the source size.

    Returns:
        :class:`Warped` at the target size. Pixels above the horizon map through the plane
        to a mirrored location and may be flagged valid: weight them with a road mask.

    Example:
        >>> warp_with_homography(torch.rand(2, 3, 8, 10), torch.eye(3).expand(2, 3, 3)).image.shape
        torch.Size([2, 3, 8, 10])
    """
    check_shape(homography, ["B", "3", "3"], "homography")
    height, width = size if size is not None else image_s.shape[-2:]
    grid = _target_pixels(homography, height, width).expand(homography.shape[0], -1, -1, -1)
    return sample(image_s, geometry.transform_pixels(homography, grid))


def warp_homography_path(
    image_s: torch.Tensor,
    gamma: torch.Tensor,
    K_t: torch.Tensor,
    K_s: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
) -> Warped:
    """Homography + residual parallax synthesis ``Ihat_f(p) = I_s(H (p + u_res(p)))``.

    One bilinear resampling of the source (the composite coordinates are computed first).

    Args:
        image_s: ``(B, C, H_s, W_s)`` source image.
        gamma: ``(B, 1, H, W)`` target gamma.
        K_t, K_s: ``(B, 3, 3)`` target / source intrinsics (px).
        R: ``(B, 3, 3)``, t: ``(B, 3)`` pose target -> source (m).
        normal: ``(B, 3)`` unit up normal (target frame).
        camera_height: ``(B,)`` target camera height (m).

    Returns:
        :class:`Warped` at the target size; invalid where the sample is outside the source.

    Example:
        >>> K = torch.tensor([[[20.0, 0.0, 5.0], [0.0, 20.0, 4.0], [0.0, 0.0, 1.0]]])
        >>> out = warp_homography_path(torch.rand(1, 3, 8, 10), torch.zeros(1, 1, 8, 10), K, K,
        ...     torch.eye(3)[None], torch.tensor([[0.0, 0.0, -1.0]]), torch.tensor([[0.0, -1.0, 0.0]]),
        ...     torch.tensor([1.5]))
        >>> out.image.shape
        torch.Size([1, 3, 8, 10])
    """
    homography = geometry.road_homography(K_t, K_s, R, t, normal, camera_height)
    flow = geometry.residual_parallax_flow(gamma, K_t, R, t, normal, camera_height)
    pixels = _target_pixels(gamma, gamma.shape[-2], gamma.shape[-1]) + flow
    return sample(image_s, geometry.transform_pixels(homography, pixels))
