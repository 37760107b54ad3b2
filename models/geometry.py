"""Road geometry of Gamma-from-Mono: pure, shape-checked functions.

Everything here follows ``docs/METHOD.md``:

Convention:
    - Camera frame: OpenCV, x right, y down, z forward. Pixel ``p = [u, v, 1]`` with ``u``
      along the width and pixel centres at integer coordinates (pixel (0, 0) is the centre of
      the top-left pixel).
    - ``r(p) = K^-1 p`` has ``r_z = 1``; a point is ``P = d * r(p)`` with ``d`` the z-depth (m).
    - ``n`` is the unit road normal in the camera frame pointing **up, away from the road**
      (a level camera has ``n ~ [0, -1, 0]``); ``h_c > 0`` is the camera height (m); the road
      plane is ``n . P + h_c = 0`` and ``h(P) = n . P + h_c`` is the height above it.
    - ``gamma = h / d`` (dimensionless): 0 on the road, > 0 above it, < 0 in a pothole.
    - Relative pose target -> source ``(R, t)``: ``P_s = R P_t + t``.
    - Layout: channels first, ``(B, C, H, W)``; per-image quantities are batched ``(B, ...)``.

All functions accept float32 and float64 tensors on any device and are differentiable.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from models.checks import (
    GeometryInputError,
    check_float,
    check_intrinsics,
    check_positive,
    check_same_batch,
    check_same_dtype,
    check_shape,
    check_unit_normal,
)

__all__ = [
    "DEFAULT_MAX_DEPTH",
    "LEVEL_NORMAL",
    "DepthResult",
    "backproject",
    "depth_from_gamma",
    "depth_parallax",
    "gamma_from_depth",
    "height_from_gamma",
    "local_normals",
    "normal_from_pitch_roll",
    "pixel_grid",
    "pixel_rays",
    "pose_vec_to_matrix",
    "project_points",
    "transform_pixels",
    "relative_pose",
    "residual_parallax_flow",
    "road_homography",
]

LEVEL_NORMAL: tuple[float, float, float] = (0.0, -1.0, 0.0)
"""Up road normal of a level camera in the camera frame (x right, y down, z forward): the one
definition (mounting normals, the normal head's initial bias, the RANSAC plane's orientation)."""

DEFAULT_MAX_DEPTH = 1000.0
"""Depth (m) reported for pixels with no finite road depth (horizon, sky, behind camera)."""

_HOMOG_EPS = 1e-6
"""Smallest |w| used when dividing by a homogeneous coordinate (sign preserved)."""


@dataclass(frozen=True)
class DepthResult:
    """Depth recovered from gamma.

    Attributes:
        depth: z-depth in metres, ``(B, 1, H, W)``, finite, in ``(0, max_depth]``.
        valid: ``(B, 1, H, W)`` bool, False where the depth was clamped (horizon, sky,
            points that would lie behind the camera).
    """

    depth: torch.Tensor
    valid: torch.Tensor


def _check_camera(K: torch.Tensor, normal: torch.Tensor, camera_height: torch.Tensor) -> None:
    check_intrinsics(K)
    check_unit_normal(normal)
    check_shape(camera_height, ["B"], "camera_height")
    check_positive(camera_height, "camera_height")
    check_same_batch(("K", K), ("normal", normal), ("camera_height", camera_height))


def _check_map(x: torch.Tensor, name: str) -> None:
    check_shape(x, ["B", "1", "H", "W"], name)
    check_float(x, name)


def _is_int(x: object) -> bool:
    """True for Python and numpy integers (not bools, not floats)."""
    try:
        operator.index(x)
    except TypeError:
        return False
    return not isinstance(x, bool)


def _safe_divisor(w: torch.Tensor, eps: float = _HOMOG_EPS) -> torch.Tensor:
    """``w`` with magnitudes below ``eps`` replaced by ``+-eps`` (sign kept, 0 -> +eps)."""
    sign = torch.where(w < 0, -torch.ones_like(w), torch.ones_like(w))
    return torch.where(w.abs() < eps, sign * eps, w)


def _dehomogenise(x: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` homogeneous pixels -> ``(B, 2, H, W)``, guarded with :func:`_safe_divisor`."""
    return x[:, :2] / _safe_divisor(x[:, 2:3])


def _apply_matrix(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3) @ (B, 3, H, W)`` per pixel -> ``(B, 3, H, W)``."""
    return torch.einsum("bij,bjhw->bihw", M, x)


def pixel_grid(
    height: int, width: int, *, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Homogeneous pixel coordinates ``[u, v, 1]`` of an image.

    Args:
        height: image height H (px).
        width: image width W (px).
        device: device of the result.
        dtype: floating dtype of the result.

    Returns:
        ``(1, 3, H, W)``: channel 0 is ``u`` (column, 0..W-1), channel 1 is ``v`` (row, 0..H-1),
        channel 2 is 1.

    Convention:
        Pixel centres at integer coordinates, pixel (0, 0) is the top-left pixel's centre.

    Example:
        >>> pixel_grid(4, 6).shape
        torch.Size([1, 3, 4, 6])
    """
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=0).unsqueeze(0)


def pixel_rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Viewing rays ``r = K^-1 [u, v, 1]`` of every pixel, scaled so that ``r_z = 1``.

    Args:
        K: intrinsics ``(B, 3, 3)`` in pixels of an ``H x W`` image.
        height: image height H (px).
        width: image width W (px).

    Returns:
        ``(B, 3, H, W)`` rays (dimensionless); a point at z-depth ``d`` is ``d * r``.

    Convention:
        OpenCV camera frame, pixel centres at integer coordinates, ``u`` along the width.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> pixel_rays(K, 24, 64).shape
        torch.Size([1, 3, 24, 64])
    """
    check_intrinsics(K)
    if not (_is_int(height) and _is_int(width)) or height <= 0 or width <= 0:
        raise GeometryInputError(f"height, width: must be positive integers, got {height!r}, {width!r}")
    grid = pixel_grid(height, width, device=K.device, dtype=K.dtype)
    return _apply_matrix(torch.linalg.inv(K), grid.expand(K.shape[0], -1, -1, -1))


def _normal_dot_rays(K: torch.Tensor, normal: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``n . r(p)`` per pixel, ``(B, 1, H, W)``."""
    rays = pixel_rays(K, height, width)
    return torch.einsum("bc,bchw->bhw", normal, rays).unsqueeze(1)


def depth_from_gamma(
    gamma: torch.Tensor,
    K: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
    max_depth: float = DEFAULT_MAX_DEPTH,
) -> DepthResult:
    """Z-depth from gamma: ``d = h_c / (gamma - n . r(p))``.

    The formula only holds where the denominator is positive. Where it is at most
    ``h_c / max_depth`` (horizon, sky, points that would be behind the camera, or simply
    farther than ``max_depth``) the depth is set to ``max_depth`` and ``valid`` is False, so
    the result is always finite. Gradients do not flow through invalid pixels.

    Args:
        gamma: ``(B, 1, H, W)`` gamma = height / depth (dimensionless).
        K: ``(B, 3, 3)`` intrinsics (px).
        normal: ``(B, 3)`` unit road normal pointing up (camera frame).
        camera_height: ``(B,)`` camera height above the road (m), > 0.
        max_depth: finite depth (m) reported at invalid pixels, > 0.

    Returns:
        :class:`DepthResult` with ``depth`` ``(B, 1, H, W)`` in metres and ``valid`` bool.

    Convention:
        z-depth (not ray length); ``n`` up; ``h = n . P + h_c``; METHOD.md identity 1.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> n = torch.tensor([[0.0, -1.0, 0.0]])
        >>> out = depth_from_gamma(torch.zeros(1, 1, 24, 64), K, n, torch.tensor([1.5]))
        >>> out.depth.shape, out.valid.shape
        (torch.Size([1, 1, 24, 64]), torch.Size([1, 1, 24, 64]))
    """
    _check_map(gamma, "gamma")
    _check_camera(K, normal, camera_height)
    check_same_batch(("gamma", gamma), ("K", K))
    check_same_dtype(("gamma", gamma), ("K", K), ("normal", normal))
    if not max_depth > 0:
        raise GeometryInputError(f"max_depth: must be > 0, got {max_depth}")
    h_c = camera_height.view(-1, 1, 1, 1).to(gamma.dtype)
    denom = gamma - _normal_dot_rays(K, normal, gamma.shape[-2], gamma.shape[-1])
    min_denom = h_c / max_depth  # d <= max_depth  <=>  denom >= h_c / max_depth
    valid = denom > min_denom
    depth = h_c / torch.where(valid, denom, min_denom.expand_as(denom))
    return DepthResult(depth=depth, valid=valid)


def height_from_gamma(gamma: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Height above the road ``h = gamma * d``.

    Args:
        gamma: ``(B, 1, H, W)`` (dimensionless).
        depth: ``(B, 1, H, W)`` z-depth (m).

    Returns:
        ``(B, 1, H, W)`` height (m), positive above the road.

    Example:
        >>> height_from_gamma(torch.zeros(2, 1, 4, 5), torch.ones(2, 1, 4, 5)).shape
        torch.Size([2, 1, 4, 5])
    """
    _check_map(gamma, "gamma")
    _check_map(depth, "depth")
    if gamma.shape != depth.shape:
        raise GeometryInputError(f"gamma, depth: shapes differ {tuple(gamma.shape)} vs {tuple(depth.shape)}")
    return gamma * depth


def gamma_from_depth(
    depth: torch.Tensor, K: torch.Tensor, normal: torch.Tensor, camera_height: torch.Tensor
) -> torch.Tensor:
    """Gamma from a depth map and a road plane: ``gamma = (n . P + h_c) / d``.

    Args:
        depth: ``(B, 1, H, W)`` z-depth (m), every value > 0 (mask sparse ground truth first).
        K: ``(B, 3, 3)`` intrinsics (px).
        normal: ``(B, 3)`` unit road normal pointing up.
        camera_height: ``(B,)`` camera height (m), > 0.

    Returns:
        ``(B, 1, H, W)`` gamma (dimensionless).

    Convention:
        ``P = d * r(p)``; since ``r_z = 1`` this equals ``n . r(p) + h_c / d``.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> n = torch.tensor([[0.0, -1.0, 0.0]])
        >>> gamma_from_depth(torch.full((1, 1, 24, 64), 5.0), K, n, torch.tensor([1.5])).shape
        torch.Size([1, 1, 24, 64])
    """
    _check_map(depth, "depth")
    check_positive(depth, "depth")
    _check_camera(K, normal, camera_height)
    check_same_batch(("depth", depth), ("K", K))
    check_same_dtype(("depth", depth), ("K", K), ("normal", normal))
    points = backproject(depth, K)
    heights = torch.einsum("bc,bchw->bhw", normal, points).unsqueeze(1) + camera_height.view(-1, 1, 1, 1)
    return heights / depth


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """3D points ``P = d * K^-1 [u, v, 1]`` of a z-depth map.

    Equivalent to ``kornia.geometry.depth.depth_to_3d_v2`` (z-depth), but channels first.

    Args:
        depth: ``(B, 1, H, W)`` z-depth (m).
        K: ``(B, 3, 3)`` intrinsics (px).

    Returns:
        ``(B, 3, H, W)`` points in the camera frame (m).

    Convention:
        OpenCV camera frame, pixel centres at integer coordinates, z-depth.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> backproject(torch.ones(1, 1, 24, 64), K).shape
        torch.Size([1, 3, 24, 64])
    """
    _check_map(depth, "depth")
    check_intrinsics(K)
    check_same_batch(("depth", depth), ("K", K))
    return depth * pixel_rays(K, depth.shape[-2], depth.shape[-1])


def local_normals(
    depth: torch.Tensor, K: torch.Tensor, spacing: int = 1, up: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-pixel surface normals from a depth map by centred differences.

    ``dx = P(u+D, v) - P(u-D, v)``, ``dy = P(u, v+D) - P(u, v-D)`` (reflection padding),
    ``n = normalize(dx x dy)``.

    Args:
        depth: ``(B, 1, H, W)`` z-depth (m).
        K: ``(B, 3, 3)`` intrinsics (px).
        spacing: half-width D of the difference stencil (px), ``1 <= D < min(H, W)``.
        up: optional ``(B, 3)`` direction; each normal is flipped so that ``n . up >= 0``.

    Returns:
        ``(B, 3, H, W)`` unit normals in the camera frame. Without ``up`` the orientation is
        that of ``dx x dy``: for a road seen by a level camera it points **down**
        (``~[0, 1, 0]``), for a fronto-parallel wall it points away from the camera.
        On the outermost D rows/columns the reflected stencil is degenerate and the
        normal is the zero vector.

    Convention:
        OpenCV camera frame; ``u`` is the last (width) dimension.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> local_normals(torch.ones(1, 1, 24, 64), K).shape
        torch.Size([1, 3, 24, 64])
    """
    points = backproject(depth, K)
    H, W = depth.shape[-2:]
    if not 1 <= spacing < min(H, W):
        raise GeometryInputError(f"spacing: must be in [1, min(H, W)), got {spacing} for {H}x{W}")
    D = spacing
    padded = F.pad(points, (D, D, D, D), mode="reflect")
    dx = padded[:, :, D:-D, 2 * D :] - padded[:, :, D:-D, : -2 * D]  # P(u+D) - P(u-D)
    dy = padded[:, :, 2 * D :, D:-D] - padded[:, :, : -2 * D, D:-D]  # P(v+D) - P(v-D)
    normals = F.normalize(torch.linalg.cross(dx, dy, dim=1), dim=1)
    if up is not None:
        check_shape(up, ["B", "3"], "up")
        check_same_batch(("depth", depth), ("up", up))
        sign = torch.einsum("bc,bchw->bhw", up.to(normals.dtype), normals).unsqueeze(1)
        normals = torch.where(sign < 0, -normals, normals)
    return normals


def road_homography(
    K_t: torch.Tensor,
    K_s: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
) -> torch.Tensor:
    """Road-plane homography from target pixels to source pixels.

    ``H = K_s (R - t n^T / h_c) K_t^-1``; for backward warping ``I_s^w(p) = I_s(H p)``.

    Args:
        K_t: ``(B, 3, 3)`` target intrinsics (px).
        K_s: ``(B, 3, 3)`` source intrinsics (px).
        R: ``(B, 3, 3)`` rotation target -> source.
        t: ``(B, 3)`` translation target -> source (m).
        normal: ``(B, 3)`` unit road normal (target frame) pointing up.
        camera_height: ``(B,)`` target camera height (m), > 0.

    Returns:
        ``(B, 3, 3)`` homography, homogeneous target pixel -> homogeneous source pixel.

    Convention:
        ``P_s = R P_t + t``; road plane ``n . P_t + h_c = 0``; METHOD.md identity 2.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> n = torch.tensor([[0.0, -1.0, 0.0]])
        >>> road_homography(K, K, torch.eye(3)[None], torch.tensor([[0.0, 0.0, -1.0]]), n, torch.tensor([1.5])).shape
        torch.Size([1, 3, 3])
    """
    check_intrinsics(K_t, "K_t")
    check_intrinsics(K_s, "K_s")
    _check_pose(R, t)
    check_unit_normal(normal)
    check_shape(camera_height, ["B"], "camera_height")
    check_positive(camera_height, "camera_height")
    check_same_batch(("K_t", K_t), ("K_s", K_s), ("R", R), ("normal", normal), ("camera_height", camera_height))
    check_same_dtype(("K_t", K_t), ("K_s", K_s), ("R", R), ("t", t), ("normal", normal))
    plane = R - t.unsqueeze(-1) * normal.unsqueeze(-2) / camera_height.view(-1, 1, 1)
    return K_s @ plane @ torch.linalg.inv(K_t)


def _check_pose(R: torch.Tensor, t: torch.Tensor) -> None:
    check_shape(R, ["B", "3", "3"], "R")
    check_float(R, "R")
    check_shape(t, ["B", "3"], "t")
    check_float(t, "t")
    check_same_batch(("R", R), ("t", t))


def residual_parallax_flow(
    gamma: torch.Tensor,
    K: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
) -> torch.Tensor:
    """Residual planar-parallax flow in the target frame (homography-aligned).

    METHOD.md: ``C_s = -R^T t``, ``h_s = h_c + n . C_s``, ``e_t = proj(K C_s)``,
    ``T_z = C_s,z h_c / h_s``, ``a = gamma T_z / h_c``, ``u_res = a / (1 - a) (p - e_t)``,
    so that ``H (p + u_res)`` is the source pixel of the point (identity 3).

    The flow is computed in the algebraically identical homogeneous form
    ``p + u_res = dehom(q)`` with ``q = [u, v, 1] - (gamma / h_s) K C_s``, whose third
    coordinate is ``1 - a``. This never divides by ``C_s,z``, so sideways motion (epipole
    at infinity) is exact. Guards: ``|1 - a|`` and ``|h_s|`` below 1e-6 are replaced by
    ``+-1e-6`` (sign kept); such pixels get a huge, finite flow that lands outside the
    image and is masked by the sampler. ``1 - a < 0`` is legitimate (the source ray of a
    point above the source camera meets the road behind the target) and is kept.

    Args:
        gamma: ``(B, 1, H, W)`` gamma (dimensionless).
        K: ``(B, 3, 3)`` target intrinsics (px); ``e_t`` uses the target camera.
        R: ``(B, 3, 3)`` rotation target -> source.
        t: ``(B, 3)`` translation target -> source (m).
        normal: ``(B, 3)`` unit road normal (target frame) pointing up.
        camera_height: ``(B,)`` target camera height (m), > 0.

    Returns:
        ``(B, 2, H, W)`` flow ``(du, dv)`` in target pixels; zero where gamma = 0.

    Convention:
        ``P_s = R P_t + t``; forward motion with the next frame as source gives
        ``T_z > 0`` and points above the road move away from the epipole.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> n = torch.tensor([[0.0, -1.0, 0.0]])
        >>> R, t = torch.eye(3)[None], torch.tensor([[0.0, 0.0, -1.0]])
        >>> residual_parallax_flow(torch.zeros(1, 1, 24, 64), K, R, t, n, torch.tensor([1.5])).shape
        torch.Size([1, 2, 24, 64])
    """
    _check_map(gamma, "gamma")
    _check_camera(K, normal, camera_height)
    _check_pose(R, t)
    check_same_batch(("gamma", gamma), ("K", K), ("R", R))
    check_same_dtype(("gamma", gamma), ("K", K), ("R", R), ("t", t), ("normal", normal))
    centre = -(R.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)  # C_s in the target frame, (B, 3)
    h_s = _safe_divisor(camera_height + (normal * centre).sum(-1))  # (B,)
    epipole_h = (K @ centre.unsqueeze(-1)).view(-1, 3, 1, 1)  # K C_s, homogeneous, (B, 3, 1, 1)
    grid = pixel_grid(gamma.shape[-2], gamma.shape[-1], device=gamma.device, dtype=gamma.dtype)
    q = grid - gamma / h_s.view(-1, 1, 1, 1) * epipole_h  # (B, 3, H, W), q_z = 1 - a
    return _dehomogenise(q) - grid[:, :2]


def depth_parallax(depth: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """How far (px) a pixel's depth moves its image in the source: the distance between where
    its point lands, ``proj(K (R d r + t))``, and where a point at infinity on the same ray
    lands, ``proj(K R r)``. Under a pixel, a photometric loss barely tells that depth from any
    farther one (a camera creeping past far buildings, the pixels near the focus of expansion).

    Args:
        depth: ``(B, 1, H, W)`` target z-depth (m), > 0.
        K: ``(B, 3, 3)`` intrinsics of target and source (px).
        R: ``(B, 3, 3)``, t: ``(B, 3)`` pose target -> source, ``P_s = R P_t + t`` (m).

    Returns:
        ``(B, 1, H, W)`` parallax (px); ``inf`` where the point is within 1 mm of the source
        camera's plane or behind it (the depth then decides whether it is seen at all).

    Convention:
        A sideways translation ``t = [-b, 0, 0]`` with ``R = I`` gives ``f_x b / d`` exactly.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> p = depth_parallax(torch.full((1, 1, 24, 64), 10.0), K, torch.eye(3)[None], torch.tensor([[-0.5, 0.0, 0.0]]))
        >>> round(p.max().item(), 4)
        5.0
    """
    _check_map(depth, "depth")
    check_intrinsics(K)
    _check_pose(R, t)
    check_same_batch(("depth", depth), ("K", K), ("R", R))
    check_same_dtype(("depth", depth), ("K", K), ("R", R), ("t", t))
    rays = torch.einsum("bij,bjhw->bihw", R, pixel_rays(K, depth.shape[-2], depth.shape[-1]))  # R r
    points = depth * rays + t.view(-1, 3, 1, 1)  # R d r + t
    moved = project_points(points, K) - project_points(rays, K)
    parallax = moved.norm(dim=1, keepdim=True)
    in_front = (points[:, 2:3] > 1e-3) & (rays[:, 2:3] > 0)
    return torch.where(in_front, parallax, torch.full_like(parallax, float("inf")))


def project_points(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection ``proj(K P)`` of a per-pixel point map.

    Args:
        points: ``(B, 3, H, W)`` points in the camera frame (m).
        K: ``(B, 3, 3)`` intrinsics (px).

    Returns:
        ``(B, 2, H, W)`` pixel coordinates ``(u, v)``. ``|z| < 1e-6`` is replaced by
        ``+-1e-6`` (sign kept), so the result is finite; points behind the camera (z < 0)
        project to their mirrored pixel and must be masked by the caller.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 90.0, 12.0], [0.0, 0.0, 1.0]]])
        >>> project_points(torch.ones(1, 3, 24, 64), K).shape
        torch.Size([1, 2, 24, 64])
    """
    check_shape(points, ["B", "3", "H", "W"], "points")
    check_float(points, "points")
    check_intrinsics(K)
    check_same_batch(("points", points), ("K", K))
    check_same_dtype(("points", points), ("K", K))
    return _dehomogenise(_apply_matrix(K, points))


def transform_pixels(homography: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Map a per-pixel coordinate map through a homography: ``dehom(H [u, v, 1])``.

    Args:
        homography: ``(B, 3, 3)``.
        pixels: ``(B, 2, H, W)`` pixel coordinates ``(u, v)``.

    Returns:
        ``(B, 2, H, W)`` mapped coordinates; ``|w| < 1e-6`` is replaced by ``+-1e-6``
        (sign kept), so the result is finite.

    Example:
        >>> transform_pixels(torch.eye(3)[None], torch.zeros(1, 2, 4, 5)).shape
        torch.Size([1, 2, 4, 5])
    """
    check_shape(homography, ["B", "3", "3"], "homography")
    check_float(homography, "homography")
    check_shape(pixels, ["B", "2", "H", "W"], "pixels")
    check_float(pixels, "pixels")
    check_same_batch(("homography", homography), ("pixels", pixels))
    check_same_dtype(("homography", homography), ("pixels", pixels))
    points = torch.cat([pixels, torch.ones_like(pixels[:, :1])], dim=1)
    return _dehomogenise(_apply_matrix(homography, points))


def pose_vec_to_matrix(axisangle: torch.Tensor, translation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation matrix and translation from a PoseNet output (target -> source).

    Args:
        axisangle: ``(B, 3)`` axis-angle rotation (rad, angle = norm).
        translation: ``(B, 3)`` translation (m).

    Returns:
        ``(R (B, 3, 3), t (B, 3))`` with ``P_s = R P_t + t``. No inversion is applied
        (unlike Monodepth2's ``transformation_from_parameters(..., invert=True)``).

    Example:
        >>> R, t = pose_vec_to_matrix(torch.zeros(2, 3), torch.zeros(2, 3))
        >>> R.shape, t.shape
        (torch.Size([2, 3, 3]), torch.Size([2, 3]))
    """
    check_shape(axisangle, ["B", "3"], "axisangle")
    check_float(axisangle, "axisangle")
    check_shape(translation, ["B", "3"], "translation")
    check_float(translation, "translation")
    check_same_batch(("axisangle", axisangle), ("translation", translation))
    return axis_angle_to_rotation_matrix(axisangle), translation


def relative_pose(T_w_tgt: torch.Tensor, T_w_src: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Relative pose target -> source from two camera-to-world poses.

    ``T_src_tgt = T_w_src^-1 T_w_tgt`` (rigid inverse), so ``P_s = R P_t + t``.

    Args:
        T_w_tgt: ``(B, 4, 4)`` target camera-to-world transform (``P_w = T P_t``).
        T_w_src: ``(B, 4, 4)`` source camera-to-world transform.

    Returns:
        ``(R (B, 3, 3), t (B, 3))``.

    Example:
        >>> R, t = relative_pose(torch.eye(4)[None], torch.eye(4)[None])
        >>> R.shape, t.shape
        (torch.Size([1, 3, 3]), torch.Size([1, 3]))
    """
    for name, T in (("T_w_tgt", T_w_tgt), ("T_w_src", T_w_src)):
        check_shape(T, ["B", "4", "4"], name)
        check_float(T, name)
    check_same_batch(("T_w_tgt", T_w_tgt), ("T_w_src", T_w_src))
    check_same_dtype(("T_w_tgt", T_w_tgt), ("T_w_src", T_w_src))
    R_src_t = T_w_src[:, :3, :3].transpose(-1, -2)
    R = R_src_t @ T_w_tgt[:, :3, :3]
    t = (R_src_t @ (T_w_tgt[:, :3, 3:] - T_w_src[:, :3, 3:])).squeeze(-1)
    return R, t


def normal_from_pitch_roll(
    pitch_deg: torch.Tensor | float,
    roll_deg: torch.Tensor | float = 0.0,
    *,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Up road normal in the camera frame from the camera's mounting angles.

    ``n = [-sin(roll) cos(pitch), -cos(roll) cos(pitch), -sin(pitch)]``.

    Args:
        pitch_deg: ``(B,)`` tensor or float, degrees; **> 0 means the camera is tilted down**
            towards the road (rotation about the camera x axis).
        roll_deg: ``(B,)`` tensor or float, degrees, applied after the pitch about the optical
            axis; **> 0 means the camera's x axis (image right) tips down**, i.e. the camera
            turns clockwise as seen from behind it.
        dtype: dtype used when both angles are Python floats.

    Returns:
        ``(B, 3)`` unit normal (B = 1 for float inputs).

    Convention:
        OpenCV camera frame, normal up. Level camera -> ``[0, -1, 0]``; pitched down by
        theta -> ``[0, -cos theta, -sin theta]`` (RSRD, ~17 deg: ``[0, -0.95, -0.29]``).

    Example:
        >>> normal_from_pitch_roll(0.0).shape
        torch.Size([1, 3])
    """
    pitch = torch.as_tensor(pitch_deg, dtype=pitch_deg.dtype if isinstance(pitch_deg, torch.Tensor) else dtype)
    roll = torch.as_tensor(roll_deg, dtype=pitch.dtype, device=pitch.device)
    check_float(pitch, "pitch_deg")
    if not (bool(torch.isfinite(pitch).all()) and bool(torch.isfinite(roll).all())):
        raise GeometryInputError(f"pitch_deg, roll_deg: must be finite, got {pitch_deg}, {roll_deg}")
    pitch, roll = torch.broadcast_tensors(pitch.reshape(-1), roll.reshape(-1))
    th, ph = torch.deg2rad(pitch), torch.deg2rad(roll)
    return torch.stack([-torch.sin(ph) * torch.cos(th), -torch.cos(ph) * torch.cos(th), -torch.sin(th)], dim=-1)
