"""The unit of self-supervised adaptation: a batch of frame triplets with their camera."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from models.checks import (
    GeometryInputError,
    check_float,
    check_intrinsics,
    check_positive,
    check_same_batch,
    check_shape,
    check_unit_normal,
)

__all__ = ["TripletBatch"]


@dataclass(frozen=True)
class TripletBatch:
    """Frame triplets ``[prev, target, next]`` of one camera model, with calibration and optional poses.

    Attributes:
        frames: ``(B, 3, 3, H, W)`` RGB in ``[0, 1]``, frame order ``[prev, target, next]``.
        K: ``(B, 3, 3)`` intrinsics (px) of the ``H x W`` frames (shared by the triplet).
        camera_height: ``(B,)`` camera height above the road (m), > 0.
        normal_ref: ``(B, 3)`` unit reference road normal (camera frame, up), e.g. from
            :func:`models.geometry.normal_from_pitch_roll`.
        poses: ``(B, 2, 4, 4)`` rigid transforms target -> source for the sources
            ``[prev, next]`` (``P_s = poses[:, i] @ P_t``), metres: given with the clip or
            estimated from it (``adaptation.pose_estimation``). None only for a batch whose
            poses a PoseNet alone provides. With a PoseNet they are its translation anchor.
        static_mask: ``(B, 1, H, W)`` bool, True where the camera sees no scene (its bonnet, a
            logo: :class:`models.static_mask.StaticMask`), left out, with a one-pixel margin
            (:attr:`scene`), of the photometric, homography and plane terms and of the gate;
            None: the whole image is scene.

    Raises:
        GeometryInputError: on wrong shapes, dtypes, or values (non-unit normal, height <= 0,
            frames outside [0, 1], pose bottom row not ``[0, 0, 0, 1]``).
    """

    frames: torch.Tensor
    K: torch.Tensor
    camera_height: torch.Tensor
    normal_ref: torch.Tensor
    poses: torch.Tensor | None = None
    static_mask: torch.Tensor | None = None

    def __post_init__(self) -> None:
        check_shape(self.frames, ["B", "3", "3", "H", "W"], "frames")
        check_float(self.frames, "frames")
        if self.frames.numel() and (self.frames.min() < 0 or self.frames.max() > 1):
            raise GeometryInputError("frames: values must lie in [0, 1]")
        check_intrinsics(self.K)
        check_shape(self.camera_height, ["B"], "camera_height")
        check_positive(self.camera_height, "camera_height")
        check_unit_normal(self.normal_ref, "normal_ref")
        named = [("frames", self.frames), ("K", self.K), ("camera_height", self.camera_height),
                 ("normal_ref", self.normal_ref)]
        if self.poses is not None:
            check_shape(self.poses, ["B", "2", "4", "4"], "poses")
            check_float(self.poses, "poses")
            bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=self.poses.dtype, device=self.poses.device)
            if not bool(torch.isfinite(self.poses).all()) or not bool((self.poses[..., 3, :] == bottom).all()):
                raise GeometryInputError("poses: must be finite rigid transforms with bottom row [0, 0, 0, 1]")
            named.append(("poses", self.poses))
        if self.static_mask is not None:
            check_shape(self.static_mask, ["B", "1", "H", "W"], "static_mask")
            if self.static_mask.dtype != torch.bool or self.static_mask.shape[-2:] != self.frames.shape[-2:]:
                raise GeometryInputError(f"static_mask: expected bool at the frames' size {tuple(self.frames.shape[-2:])}, "
                                         f"got {self.static_mask.dtype} {tuple(self.static_mask.shape[-2:])}")
            named.append(("static_mask", self.static_mask))
        check_same_batch(*named)

    @property
    def scene(self) -> torch.Tensor | None:
        """``(B, 1, H, W)`` bool, True where the frames show the scene, at least one pixel from the
        static mask (SSIM's 3 x 3 window holds none of it); None without a static mask."""
        if self.static_mask is None:
            return None
        near = F.max_pool2d(self.static_mask.float(), kernel_size=3, stride=1, padding=1)
        return near == 0

    @property
    def target(self) -> torch.Tensor:
        """``(B, 3, H, W)`` the centre frame (target)."""
        return self.frames[:, 1]

    @property
    def sources(self) -> list[torch.Tensor]:
        """``[(B, 3, H, W)] * 2`` the frames prev and next."""
        return [self.frames[:, 0], self.frames[:, 2]]

    def source_pose(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(R (B, 3, 3), t (B, 3))`` target -> source for source ``index`` (0: prev, 1: next)."""
        if self.poses is None:
            raise GeometryInputError("poses: this batch carries no poses")
        T = self.poses[:, index]
        return T[:, :3, :3], T[:, :3, 3]

    def to(self, device: torch.device | str) -> TripletBatch:
        """A copy of the batch on ``device``."""
        return TripletBatch(
            frames=self.frames.to(device),
            K=self.K.to(device),
            camera_height=self.camera_height.to(device),
            normal_ref=self.normal_ref.to(device),
            poses=None if self.poses is None else self.poses.to(device),
            static_mask=None if self.static_mask is None else self.static_mask.to(device),
        )
