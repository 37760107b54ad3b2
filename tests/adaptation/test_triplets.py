"""The one triplet source (adaptation/triplets.py): motion gate, held-out split, poses, batches."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from adaptation.triplets import (
    ClipFrames,
    MotionConfig,
    PoseMode,
    SourceConfig,
    StaticClipError,
    TripletSource,
    moving_targets,
    require_motion,
    split_heldout,
)
from models.checks import GeometryInputError
from models.static_mask import StaticMask

W, H = 128, 64


@pytest.fixture(scope="module")
def clip(clip_frames) -> ClipFrames:  # noqa: ANN001 - the conftest factory
    return clip_frames("kitti-like", 10, 0, W, H)


def test_moving_clip_has_triplets(clip: ClipFrames) -> None:
    assert moving_targets(clip.frames, clip.poses, MotionConfig()) == list(range(1, 9))


def test_static_frames_and_static_poses_rejected(clip: ClipFrames) -> None:
    with pytest.raises(StaticClipError, match="static clip"):
        require_motion([clip.frames[0]] * 5, None, MotionConfig())
    still = np.repeat(clip.poses[:1], 10, axis=0)
    with pytest.raises(StaticClipError, match="camera step"):
        require_motion(clip.frames, still, MotionConfig())


def test_split_is_disjoint() -> None:
    split = split_heldout(list(range(1, 11)), 0.25)
    held_frames = {f for t in split.heldout for f in (t - 1, t, t + 1)}
    train_frames = {f for t in split.train for f in (t - 1, t, t + 1)}
    assert split.heldout and split.train and not held_frames & train_frames
    with pytest.raises(StaticClipError):
        split_heldout([1, 2], 0.5)


def test_given_poses_batches_shapes_scaled_K_and_relative_poses(clip: ClipFrames) -> None:
    source = TripletSource([clip], (64, 32), SourceConfig(pose_mode=PoseMode.given))
    train_frames = {f for r in source.train for f in range(r.prev, r.next + 1)}
    held_frames = {f for r in source.heldout for f in range(r.prev, r.next + 1)}
    assert source.train and source.heldout and not train_frames & held_frames
    b = source.batch([0, 1])
    assert tuple(b.frames.shape) == (2, 3, 3, 32, 64) and tuple(b.poses.shape) == (2, 2, 4, 4)
    assert float(b.K[0, 0, 0]) == pytest.approx(clip.K[0, 0] / 2)
    assert float(b.K[0, 0, 2]) == pytest.approx((clip.K[0, 2] + 0.5) / 2 - 0.5)
    t = source.train[0].target
    expected = np.linalg.inv(clip.poses[t - 1]) @ clip.poses[t]  # target t -> source t-1
    np.testing.assert_allclose(b.poses[0, 0].numpy(), expected, atol=1e-5)
    assert torch.equal(source.target_images([0, 1]), b.frames[:, 1])


def test_the_cameras_static_mask_reaches_pose_estimation_and_every_batch(clip: ClipFrames, clip_frames) -> None:  # noqa: ANN001
    # a textured bonnet over the bottom quarter of every frame holds every pair's median track
    # still: no pose without the mask, poses and triplets with it, and batches that carry it
    drive = clip_frames("high-wide-potholes", 14, 1, 640, 192)  # pose estimation needs the resolution
    bonnet_mask = StaticMask.from_lists([[[0, 0.75], [1, 0.75], [1, 1], [0, 1]]])
    inside = bonnet_mask.mask(192, 640)
    texture = np.random.default_rng(0).integers(0, 255, (192, 640, 3), dtype=np.uint8)
    frames = [np.where(inside[..., None], texture, f) for f in drive.frames]
    bonnet = replace(drive, frames=frames, poses=None)
    with pytest.raises(StaticClipError, match="0 training and 0 held-out") as refused:  # its corners never move
        TripletSource([bonnet], (64, 32), SourceConfig(pose_mode=PoseMode.estimated))
    assert "give the camera a static_mask" in str(refused.value)  # and the error says what to do
    with pytest.raises(StaticClipError, match="give the camera a static_mask"):  # the upload's check says it too
        require_motion(frames, None, MotionConfig())
    assert require_motion(frames, None, MotionConfig(), static_mask=bonnet_mask)
    logo = StaticMask.from_lists([[[0, 0], [0.1, 0], [0.1, 0.1]]])  # a mask, but not over the bonnet
    with pytest.raises(StaticClipError, match="extend the camera's static_mask"):
        TripletSource([replace(bonnet, static_mask=logo)], (64, 32), SourceConfig(pose_mode=PoseMode.estimated))
    every_frame = SourceConfig(pose_mode=PoseMode.estimated, keyframes=None)  # then the pose pairs say 'static'
    with pytest.raises(StaticClipError, match=r"pose pairs dropped: \{'static'") as refused:
        TripletSource([bonnet], (64, 32), every_frame)
    assert "give the camera a static_mask" in str(refused.value)
    source = TripletSource([replace(bonnet, static_mask=bonnet_mask)], (64, 32), SourceConfig(pose_mode=PoseMode.estimated))
    b = source.batch([0])
    assert b.static_mask is not None and tuple(b.static_mask.shape) == (1, 1, 32, 64)
    np.testing.assert_array_equal(b.static_mask[0, 0].numpy(), bonnet_mask.mask(32, 64))
    held = source.heldout_batch()
    assert not (held.scene & held.static_mask).any() and 0 < held.scene.sum() < (~held.static_mask).sum()
    assert TripletSource([clip], (64, 32), SourceConfig(pose_mode=PoseMode.given)).batch([0]).static_mask is None


def test_given_mode_needs_poses(clip: ClipFrames) -> None:
    no_poses = ClipFrames(frames=clip.frames, K=clip.K, camera_height=clip.camera_height, normal_ref=clip.normal_ref)
    with pytest.raises(GeometryInputError, match="no poses"):
        TripletSource([no_poses], (64, 32), SourceConfig(pose_mode=PoseMode.given))


def test_static_clip_gives_a_named_error(clip: ClipFrames) -> None:
    static = ClipFrames(frames=[clip.frames[0]] * 8, K=clip.K, camera_height=clip.camera_height,
                        normal_ref=clip.normal_ref, poses=np.repeat(clip.poses[:1], 8, axis=0))
    with pytest.raises(StaticClipError, match="0 training and 0 held-out usable triplets") as refused:
        TripletSource([static], (64, 32), SourceConfig(pose_mode=PoseMode.given))
    assert "static_mask" not in str(refused.value)  # frames that do not change: no bonnet hint


def test_no_heldout_split_keeps_every_moving_target(clip: ClipFrames) -> None:
    source = TripletSource([clip], (64, 32), SourceConfig(pose_mode=PoseMode.given, heldout_fraction=0.0))
    assert [r.target for r in source.train] == list(range(1, 9)) and not source.heldout
    with pytest.raises(StaticClipError, match="no held-out"):
        source.heldout_batch()
