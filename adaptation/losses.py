"""Self-supervised losses of Gamma-from-Mono (METHOD.md "Losses").

``L = L_photo + w_homo L_homo + w_norm L_norm + w_plane L_plane
+ w_smooth L_smooth (+ w_anchor L_anchor with a PoseNet) (+ w_keep L_keep with a parent)`` with ``L_photo = min_s pe(Ihat_d_s, I_t)``
(auto-masked, averaged over valid pixels and over the scales, Monodepth2 style: every
scale's gamma is upsampled to the full resolution before warping).

Two departures from the paper, both from METHOD.md's checked identities:

- The homography + residual-flow view ``Ihat_f`` is the depth-path view ``Ihat_d``
  resampled at the same point (identity 3), so its photometric term equals the depth
  term to float precision (measured: to 4 digits on real video) and doubled the cost: the
  loss uses the depth path only. ``adaptation.view_synthesis.warp_homography_path`` keeps the
  flow-path view, tested equal to the depth path.
- ``L_plane``: depth cannot see a tilt of the plane with re-expressed gamma (identity 5).
  Once metric poses have made the depth right, road gamma is exactly the normal head's
  error, linear in the ray (``(n - s n*) . r``), so that trend is penalised
  (:func:`road_gamma_trend`); ``L_homo`` sees the plane too, weakly (a fraction of a pixel
  per degree). ``L_norm`` keeps the paper's hinge to the mounting normal as the
  prior.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import kornia
import torch
import torch.nn.functional as F

from adaptation.photometric import automask, min_over_sources, photometric_error
from adaptation.road_mask import road_mask
from adaptation.view_synthesis import Warped, warp_depth_path, warp_with_homography
from models import geometry
from models.checks import GeometryInputError, check_shape

__all__ = [
    "LossConfig",
    "LossTerms",
    "ParentView",
    "SourceView",
    "compute_depth_losses",
    "compute_losses",
    "masked_mean",
    "road_gamma_trend",
    "normal_loss",
    "smoothness_loss",
    "unobservable_pixels",
]


@dataclass(frozen=True)
class LossConfig:
    """Weights and switches of the self-supervised objective (defaults: the paper's).

    Attributes:
        w_homo: weight of the road-homography loss ``L_homo``.
        w_norm: weight of the normal-consistency loss ``L_norm``.
        w_smooth: weight of the edge-aware smoothness ``L_smooth``.
        w_plane: weight of ``L_plane = |a|``, the linear-in-the-ray trend of road gamma
            (:func:`road_gamma_trend`): 0 iff the normal head agrees with the plane of its own
            road depth. Its gradient goes into gamma; the photometric loss keeps the depth, so
            the two together move the prediction along the gauge until road gamma is flat.
        w_pose_anchor: weight of ``L_anchor``, the mean L1 distance (m) between the
            PoseNet-corrected translation and the batch's fixed metric poses (learned-pose
            mode only).
        w_keep: weight of ``L_keep``, the mean L1 distance between the decoder's scale-0 sigmoid
            map (signed-log gamma) and the frozen parent's, on the pixels the clip cannot see the
            depth of (:func:`unobservable_pixels`: the parent's depth moves them under
            ``keep_parallax_px`` in at least one source, whose error the minimum reprojection then
            takes whatever the depth). The photometric loss is flat in depth there (a creeping
            camera, the pixels around the focus of expansion), so without it they follow what the
            network learns elsewhere. 0 (the default): the paper's objective; what 1 gains and
            costs is in ``benchmarks/results/keep/``.
        keep_parallax_px: parallax (px, at the training resolution) under which a pixel's depth
            counts as unseen by the clip.
        theta_thres_deg: hinge angle of ``L_norm`` (degrees).
        ssim_alpha: SSIM weight inside ``pe`` (the L1 weight is ``1 - ssim_alpha``).
        use_homography_loss: include ``L_homo``. On by default in every pose mode: it is
            one of the two terms that see the road plane's tilt (METHOD.md identity 5).
        automask: Monodepth2 auto-masking of the photometric terms.
        scales: decoder scales used by the photometric and smoothness terms.
        road_tol_deg: tolerance angle of the road mask (degrees).
        max_depth: depth (m) at which depth-from-gamma is clamped and masked.
    """

    w_homo: float = 1.0
    w_norm: float = 0.1
    w_smooth: float = 0.01
    w_pose_anchor: float = 0.1
    w_plane: float = 0.3
    w_keep: float = 0.0
    keep_parallax_px: float = 1.0
    theta_thres_deg: float = 5.0
    ssim_alpha: float = 0.85
    use_homography_loss: bool = True
    automask: bool = True
    scales: tuple[int, ...] = (0, 1, 2, 3)
    road_tol_deg: float = 15.0
    max_depth: float = geometry.DEFAULT_MAX_DEPTH

    def __post_init__(self) -> None:
        for name in ("w_homo", "w_norm", "w_smooth", "w_pose_anchor", "w_keep", "keep_parallax_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"LossConfig.{name}: must be a finite number >= 0, got {value}")
        if not 0 < self.theta_thres_deg < 90:
            raise ValueError(f"LossConfig.theta_thres_deg: must be in (0, 90), got {self.theta_thres_deg}")
        if not 0 <= self.ssim_alpha <= 1:
            raise ValueError(f"LossConfig.ssim_alpha: must be in [0, 1], got {self.ssim_alpha}")
        if not self.scales or any(s < 0 for s in self.scales) or len(set(self.scales)) != len(self.scales):
            raise ValueError(f"LossConfig.scales: need distinct non-negative scales, got {self.scales}")
        if not self.max_depth > 0:
            raise ValueError(f"LossConfig.max_depth: must be > 0, got {self.max_depth}")


@dataclass(frozen=True)
class SourceView:
    """One source frame and its pose relative to the target.

    Attributes:
        image: ``(B, 3, H, W)`` source frame in ``[0, 1]``.
        R: ``(B, 3, 3)`` rotation target -> source.
        t: ``(B, 3)`` translation target -> source (m), ``P_s = R P_t + t``.
    """

    image: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor


@dataclass(frozen=True)
class ParentView:
    """The parent's prediction of the batch's targets (detached): what ``L_keep`` holds the
    pixels the clip cannot see the depth of to.

    Attributes:
        sigmoid: ``(B, 1, H, W)`` the parent decoder's scale-0 sigmoid map (signed-log gamma).
        depth: ``(B, 1, H, W)`` the parent's depth (m) at the target's size: it decides which
            pixels those are (the candidate's own depth would let it drift out of them).
    """

    sigmoid: torch.Tensor
    depth: torch.Tensor


@dataclass(frozen=True)
class LossTerms:
    """The objective and its parts.

    Attributes:
        total: scalar tensor to back-propagate.
        photo_depth: depth-path photometric term (mean over scales).
        homography: ``L_homo`` (0 when disabled).
        normal: ``L_norm`` (batch mean).
        plane: ``L_plane`` (0 when ``w_plane`` is 0).
        pose_anchor: ``L_anchor`` (0 without a PoseNet).
        keep: ``L_keep`` (0 without a reference).
        keep_fraction: fraction of the pixels ``L_keep`` holds to the reference.
        smooth: ``L_smooth`` (Monodepth2 scale weighting, mean over scales).
        valid_fraction: fraction of pixels used by the first scale's depth-path
            photometric term (in-image and not auto-masked).
    """

    total: torch.Tensor
    photo_depth: float
    homography: float
    normal: float
    smooth: float
    valid_fraction: float
    pose_anchor: float = 0.0
    plane: float = 0.0
    keep: float = 0.0
    keep_fraction: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """All terms as floats, for logging."""
        return {
            "total": float(self.total.detach()),
            "photo_depth": self.photo_depth,
            "homography": self.homography,
            "normal": self.normal,
            "plane": self.plane,
            "pose_anchor": self.pose_anchor,
            "smooth": self.smooth,
            "valid_fraction": self.valid_fraction,
            "keep": self.keep,
            "keep_fraction": self.keep_fraction,
        }


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over the pixels where ``mask`` (bool or [0, 1]) is set; 0 if none.

    Example:
        >>> masked_mean(torch.tensor([1.0, 3.0]), torch.tensor([True, False])).item()
        1.0
    """
    weight = mask.to(values.dtype)
    return (values * weight).sum() / weight.sum().clamp_min(1.0)


def normal_loss(n_pred: torch.Tensor, n_ref: torch.Tensor, theta_thres_deg: float = 5.0) -> torch.Tensor:
    """Hinge angular loss ``(1 - cos dtheta) + relu(cos theta_thres - cos dtheta)^2`` per sample.

    Args:
        n_pred: ``(B, 3)`` predicted normals (need not be unit).
        n_ref: ``(B, 3)`` reference normals.
        theta_thres_deg: angle (degrees) beyond which the quadratic hinge is active.

    Returns:
        ``(B,)`` loss; exactly 0 when ``n_pred == n_ref``.

    Example:
        >>> normal_loss(torch.tensor([[0.0, -1.0, 0.0]]), torch.tensor([[0.0, -1.0, 0.0]]))
        tensor([0.])
    """
    check_shape(n_pred, ["B", "3"], "n_pred")
    check_shape(n_ref, ["B", "3"], "n_ref")
    n_ref = n_ref.to(n_pred)
    # sqrt(|a|^2 |b|^2) rather than |a| |b|: exactly |a|^2 when a == b, so cos is exactly 1
    norms = ((n_pred * n_pred).sum(-1) * (n_ref * n_ref).sum(-1)).clamp_min(1e-24).sqrt()
    cos = ((n_pred * n_ref).sum(-1) / norms).clamp(-1.0, 1.0)
    cos_thres = math.cos(math.radians(theta_thres_deg))
    return (1.0 - cos) + F.relu(cos_thres - cos) ** 2


def smoothness_loss(prediction: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness (Monodepth2) of the mean-normalised prediction.

    ``x / mean(x)`` per image, then ``kornia.losses.inverse_depth_smoothness_loss``
    (``mean |dx| exp(-mean_c |dI/dx|) + mean |dy| exp(-mean_c |dI/dy|)``, identical to
    Monodepth2's ``get_smooth_loss``).

    Args:
        prediction: ``(B, 1, h, w)`` a positive map (the decoder's sigmoid output).
        image: ``(B, 3, h, w)`` the target frame at the same size.

    Returns:
        scalar loss.

    Example:
        >>> smoothness_loss(torch.rand(2, 1, 8, 10), torch.rand(2, 3, 8, 10)).shape
        torch.Size([])
    """
    check_shape(prediction, ["B", "1", "H", "W"], "prediction")
    check_shape(image, ["B", "3", "H", "W"], "image")
    normalised = prediction / (prediction.mean(dim=(2, 3), keepdim=True) + 1e-7)
    return kornia.losses.inverse_depth_smoothness_loss(normalised, image)


@dataclass(frozen=True)
class PathError:
    """Per-pixel minimum error over the sources of one synthesis path, and where it counts
    (in-image for some source and, with auto-masking, better than every unwarped source)."""

    error: torch.Tensor  # (B, 1, H, W)
    valid: torch.Tensor  # (B, 1, H, W) bool


def _path_error(
    warps: Sequence[Warped], target: torch.Tensor, alpha: float, identity: Sequence[torch.Tensor] | None,
    scene: torch.Tensor | None = None,
) -> PathError:
    """``min_s pe(warp_s, I_t)`` over in-image samples, auto-masked when ``identity`` is given,
    and limited to ``scene`` (the pixels off the camera's static mask) when it is given."""
    errors = [photometric_error(w.image, target, alpha) for w in warps]
    valids = [w.valid for w in warps]
    error = min_over_sources(errors, valids)
    valid = torch.stack(valids).any(dim=0)
    if identity is not None:
        valid = valid & automask(error, identity)
    if scene is not None:
        valid = valid & scene
    return PathError(error=error, valid=valid)


def _scene_warp(warp: Callable[[torch.Tensor], Warped], image: torch.Tensor, scene: torch.Tensor | None) -> Warped:
    """``warp(image)``, and not valid where the bilinear sample touches a source pixel off the
    ``scene`` (the static mask and the pixel's margin around it that ``TripletBatch.scene``
    keeps): a source is the same camera's frame, so its mask is the target's. What is off the
    scene travels as a fourth channel through the same warp (one sampling, not two); the warp's
    zero padding then reads as scene, so a sample a rounding error past the image's edge keeps
    the warp's own verdict. A pixel whose 3 x 3 neighbours' samples touch it is out too: SSIM's
    window reads them."""
    if scene is None:
        return warp(image)
    both = warp(torch.cat([image, (~scene).to(image.dtype)], dim=1))
    touched = F.max_pool2d(both.image[:, -1:], kernel_size=3, stride=1, padding=1)
    return Warped(image=both.image[:, :-1], valid=both.valid & (touched < 1e-4))


def _upsample(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)


def _photometric_at_scale(
    gamma: torch.Tensor,
    target: torch.Tensor,
    sources: Sequence[SourceView],
    K: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
    identity: Sequence[torch.Tensor] | None,
    cfg: LossConfig,
    scene: torch.Tensor | None,
) -> PathError:
    """Depth-path errors for one decoder scale, gamma upsampled to full size.

    Pixels whose depth is clamped (sky, horizon) stay in the loss with the clamped, far
    depth, so a network cannot escape the loss by predicting invalid depths.
    """
    gamma = _upsample(gamma, target)
    depth = geometry.depth_from_gamma(gamma, K, normal, camera_height, max_depth=cfg.max_depth).depth
    depth_warps = [_scene_warp(partial(warp_depth_path, depth=depth, K_t=K, K_s=K, R=src.R, t=src.t), src.image, scene)
                   for src in sources]
    return _path_error(depth_warps, target, cfg.ssim_alpha, identity, scene)


def depth_path_errors(
    target: torch.Tensor,
    sources: Sequence[SourceView],
    gamma: Sequence[torch.Tensor],
    normal: torch.Tensor,
    K: torch.Tensor,
    camera_height: torch.Tensor,
    cfg: LossConfig,
    scene: torch.Tensor | None = None,
) -> list[PathError]:
    """The depth-path photometric error maps of ``L_photo``, one per scale of ``cfg.scales``
    (full resolution, ``(B, 1, H, W)``), without reducing them: the gate scores two networks on
    the pixels both of their masks keep (arguments as :func:`compute_losses`)."""
    identity = _identity_errors(target, sources, cfg)
    return [_photometric_at_scale(gamma[s], target, sources, K, normal, camera_height, identity, cfg, scene)
            for s in cfg.scales]


def unobservable_pixels(depth: torch.Tensor, K: torch.Tensor, sources: Sequence[SourceView],
                        max_parallax_px: float) -> torch.Tensor:
    """``(B, 1, H, W)`` bool: the pixels whose ``depth`` (m, ``(B, 1, H, W)``) moves their image
    under ``max_parallax_px`` in at least one source (:func:`models.geometry.depth_parallax`).
    The photometric term's minimum over the sources then takes that source's error, which barely
    changes with the depth, so the loss cannot tell it from a farther one."""
    parallax = torch.stack([geometry.depth_parallax(depth, K, src.R, src.t) for src in sources])
    return parallax.amin(dim=0) < max_parallax_px


def _keep_loss(sigmoid: torch.Tensor, parent: ParentView, K: torch.Tensor, sources: Sequence[SourceView],
               cfg: LossConfig, scene: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """``L_keep`` (:attr:`LossConfig.w_keep`) of the candidate's scale-0 ``sigmoid`` ``(B, 1, h, w)``:
    the scalar mean ``|sigmoid - parent.sigmoid|`` over the held pixels, and those pixels,
    ``(B, 1, H, W)`` bool at the parent's (the target's) size."""
    held = unobservable_pixels(parent.depth, K, sources, cfg.keep_parallax_px)  # a bool mask: no gradient
    if scene is not None:
        held = held & scene
    return masked_mean((_upsample(sigmoid, parent.sigmoid) - parent.sigmoid).abs(), held), held


def road_gamma_trend(gamma: torch.Tensor, K: torch.Tensor, weight: torch.Tensor, robust_scale: float = 0.01,
                     iterations: int = 3) -> torch.Tensor:
    """The part of road gamma that is linear in the ray: ``a`` of ``gamma ~ a . r`` on the road.

    Road pixels lie on a plane ``n* . P + h* = 0``, so with the predicted normal ``n`` their
    gamma is exactly ``(n - s n*) . r`` (``s = h_c / h*``, from ``gamma = h_c / d + n . r``):
    ``a = 0`` iff the normal head agrees with the plane its own depth puts the road on, and
    the road plane of the depth is ``normalize(n - a)``. It is the gauge direction of
    METHOD.md identity 5: a tilted normal with re-expressed gamma moves ``a`` and not the
    depth. Weighted least squares over the road, with iterated Cauchy weights
    ``1 / (1 + (res / robust_scale)^2)`` (held fixed, no gradient) so that bumps and potholes
    barely count; the gradient flows into ``gamma``.

    Args:
        gamma: ``(B, 1, H, W)`` predicted gamma.
        K: ``(B, 3, 3)`` intrinsics (px).
        weight: ``(B, 1, H, W)`` road weights in ``[0, 1]`` (e.g. :func:`road_mask`), detached.
        robust_scale: gamma residual at which a pixel's weight halves.
        iterations: re-weighting rounds after the first fit.

    Returns:
        ``(B, 3)``, 0 where the road weights are too few (under 16 pixels' worth).

    Example:
        >>> K = torch.tensor([[[50.0, 0, 31.5], [0, 50.0, 15.5], [0, 0, 1]]])
        >>> road_gamma_trend(torch.zeros(1, 1, 32, 64), K, torch.ones(1, 1, 32, 64)).abs().max().item()
        0.0
    """
    check_shape(gamma, ["B", "1", "H", "W"], "gamma")
    B, _, H, W = gamma.shape
    rays = geometry.pixel_rays(K.to(gamma.dtype), H, W).flatten(2)  # (B, 3, HW)
    g = gamma.flatten(1)  # (B, HW)
    base = weight.detach().to(gamma.dtype).flatten(1)
    eye = 1e-6 * torch.eye(3, dtype=gamma.dtype, device=gamma.device)

    def fit(w: torch.Tensor) -> torch.Tensor:
        A = torch.einsum("bn,bin,bjn->bij", w, rays, rays) + eye
        return torch.linalg.solve(A, torch.einsum("bn,bin,bn->bi", w, rays, g))

    w = base
    with torch.no_grad():
        for _ in range(iterations):
            residual = g - torch.einsum("bi,bin->bn", fit(w), rays)
            w = base / (1.0 + (residual / robust_scale) ** 2)
    a = fit(w)
    enough = base.sum(dim=1) >= 16.0
    return torch.where(enough[:, None], a, torch.zeros_like(a))


def _road_weights(gamma_full: torch.Tensor, K: torch.Tensor, normal: torch.Tensor, camera_height: torch.Tensor,
                  cfg: LossConfig) -> torch.Tensor:
    """The road mask (:func:`road_mask`, detached) of the depth implied by ``gamma_full``."""
    depth = geometry.depth_from_gamma(gamma_full, K, normal, camera_height, max_depth=cfg.max_depth).depth
    return road_mask(depth, K, normal, cfg.road_tol_deg)


def _homography_loss(
    target: torch.Tensor,
    sources: Sequence[SourceView],
    K: torch.Tensor,
    normal: torch.Tensor,
    camera_height: torch.Tensor,
    mask: torch.Tensor,
    cfg: LossConfig,
    scene: torch.Tensor | None,
) -> torch.Tensor:
    """``mean(M_road * min_s pe(I_s^w, I_t))`` over in-image pixels (no auto-mask), a sample
    off the source's ``scene`` not counted.

    ``mask`` is the road mask from the detached depth and normal (:func:`road_mask`).
    """
    homographies = [geometry.road_homography(K, K, src.R, src.t, normal, camera_height) for src in sources]
    warps = [_scene_warp(partial(warp_with_homography, homography=h), src.image, scene)
             for src, h in zip(sources, homographies)]
    path = _path_error(warps, target, cfg.ssim_alpha, identity=None)
    return masked_mean(mask * path.error, path.valid)


def _identity_errors(target: torch.Tensor, sources: Sequence[SourceView], cfg: LossConfig) -> list[torch.Tensor] | None:
    """Errors of the unwarped sources (Monodepth2 auto-masking), or None when it is off."""
    if not cfg.automask:
        return None
    return [photometric_error(src.image, target, cfg.ssim_alpha) for src in sources]


def _multiscale_smoothness(maps: Sequence[torch.Tensor], target: torch.Tensor, scales: Sequence[int]) -> torch.Tensor:
    """Edge-aware smoothness of each scale's map against the target at that size, ``/ 2^s``."""
    return torch.stack([
        smoothness_loss(maps[s], F.interpolate(target, size=maps[s].shape[-2:], mode="area")) / 2**s
        for s in scales
    ]).mean()


def compute_losses(
    target: torch.Tensor,
    sources: Sequence[SourceView],
    gamma: Sequence[torch.Tensor],
    sigmoid: Sequence[torch.Tensor],
    normal_pred: torch.Tensor,
    K: torch.Tensor,
    camera_height: torch.Tensor,
    normal_ref: torch.Tensor,
    cfg: LossConfig,
    scene: torch.Tensor | None = None,
    parent: ParentView | None = None,
) -> LossTerms:
    """The full self-supervised objective for one batch.

    Args:
        target: ``(B, 3, H, W)`` target frame in ``[0, 1]``.
        sources: the source views with their target -> source poses.
        gamma: decoder gamma maps, scale 0 first, ``(B, 1, H/2^s, W/2^s)``.
        sigmoid: the matching sigmoid maps (smoothness is applied to them).
        normal_pred: ``(B, 3)`` predicted unit up normal.
        K: ``(B, 3, 3)`` intrinsics of the full-resolution frames (px).
        camera_height: ``(B,)`` camera height (m).
        normal_ref: ``(B, 3)`` reference normal for ``L_norm``.
        cfg: weights and switches.
        scene: ``(B, 1, H, W)`` bool, the pixels that show the scene
            (:attr:`adaptation.batch.TripletBatch.scene`); the others (a bonnet, a logo) are
            left out of the photometric, homography and plane terms, and so is a target pixel's
            warp from a source whose sample touches them there (the sources are the same
            camera's frames). None: every pixel.
        parent: the parent's prediction of ``target``, for ``L_keep`` (None, or ``cfg.w_keep``
            0: no ``L_keep``).

    Returns:
        :class:`LossTerms` (``pose_anchor`` is added by the caller that owns the PoseNet).
    """
    check_shape(target, ["B", "3", "H", "W"], "target")
    if not sources:
        raise GeometryInputError("sources: need at least one source view")
    if max(cfg.scales) >= min(len(gamma), len(sigmoid)):
        raise GeometryInputError(f"gamma: {len(gamma)} scales given, LossConfig.scales needs {cfg.scales}")
    photo = depth_path_errors(target, sources, gamma, normal_pred, K, camera_height, cfg, scene)
    photo_depth = torch.stack([masked_mean(d.error, d.valid) for d in photo]).mean()
    total = photo_depth
    smooth = _multiscale_smoothness(sigmoid, target, cfg.scales)
    norm = normal_loss(normal_pred, normal_ref, cfg.theta_thres_deg).mean()
    total = total + cfg.w_norm * norm + cfg.w_smooth * smooth
    gamma_full = _upsample(gamma[0], target)
    mask = _road_weights(gamma_full, K, normal_pred, camera_height, cfg)
    if scene is not None:
        mask = mask * scene
    homo = torch.zeros((), dtype=total.dtype, device=total.device)
    if cfg.use_homography_loss:
        homo = _homography_loss(target, sources, K, normal_pred, camera_height, mask, cfg, scene)
        total = total + cfg.w_homo * homo
    plane = torch.zeros((), dtype=total.dtype, device=total.device)
    if cfg.w_plane > 0:
        plane = road_gamma_trend(gamma_full, K, mask).norm(dim=1).mean()
        total = total + cfg.w_plane * plane
    keep = torch.zeros((), dtype=total.dtype, device=total.device)
    keep_fraction = 0.0
    if parent is not None and cfg.w_keep > 0:
        keep, held = _keep_loss(sigmoid[0], parent, K, sources, cfg, scene)
        total = total + cfg.w_keep * keep
        keep_fraction = float(held.float().mean())
    return LossTerms(
        total=total,
        photo_depth=float(photo_depth.detach()),
        homography=float(homo.detach()),
        normal=float(norm.detach()),
        smooth=float(smooth.detach()),
        valid_fraction=float(photo[0].valid.float().mean()),
        plane=float(plane.detach()),
        keep=float(keep.detach()),
        keep_fraction=keep_fraction,
    )


def compute_depth_losses(
    target: torch.Tensor,
    sources: Sequence[SourceView],
    depth: Sequence[torch.Tensor],
    disparity: Sequence[torch.Tensor],
    K: torch.Tensor,
    cfg: LossConfig,
    scene: torch.Tensor | None = None,
) -> LossTerms:
    """Monodepth2's objective for the depth-only baseline: the depth-path photometric term
    (min over sources, auto-masked, every scale upsampled) plus edge-aware smoothness of the
    disparity. Same pieces and weights as :func:`compute_losses`, without the gamma terms.

    Args:
        target: ``(B, 3, H, W)`` target frame in ``[0, 1]``.
        sources: the source views with their target -> source poses.
        depth: depth maps (m), scale 0 first, ``(B, 1, H/2^s, W/2^s)``.
        disparity: the matching sigmoid disparities.
        K: ``(B, 3, 3)`` intrinsics at full resolution (px).
        cfg: weights and switches (``w_smooth``, ``automask``, ``scales``).
        scene: as in :func:`compute_losses`.
    """
    check_shape(target, ["B", "3", "H", "W"], "target")
    if not sources:
        raise GeometryInputError("sources: need at least one source view")
    identity = _identity_errors(target, sources, cfg)
    paths = []
    for s in cfg.scales:
        d = _upsample(depth[s], target)
        warps = [_scene_warp(partial(warp_depth_path, depth=d, K_t=K, K_s=K, R=src.R, t=src.t), src.image, scene)
                 for src in sources]
        paths.append(_path_error(warps, target, cfg.ssim_alpha, identity, scene))
    photo = torch.stack([masked_mean(p.error, p.valid) for p in paths]).mean()
    smooth = _multiscale_smoothness(disparity, target, cfg.scales)
    total = photo + cfg.w_smooth * smooth
    return LossTerms(
        total=total,
        photo_depth=float(photo.detach()),
        homography=0.0,
        normal=0.0,
        smooth=float(smooth.detach()),
        valid_fraction=float(paths[0].valid.float().mean()),
    )
