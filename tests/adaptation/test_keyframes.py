"""adaptation/keyframes.py and its use by the triplet source: a camera creeping at 0.1 m a frame
gets keyframes about 0.6 m apart, pose estimation over them passes where it fails frame by frame,
and the triplets name the clip's own frame indices; at driving speed every frame is a keyframe."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptation.keyframes import KeyframeConfig, select_keyframes
from adaptation.synthetic.domains import render_clip
from adaptation.triplets import ClipFrames, PoseMode, SourceConfig, StaticClipError, TripletSource


def _clip(speed_m: float, n: int) -> ClipFrames:
    frames = render_clip(f"kitti-like@{speed_m}", n, seed=0)
    return ClipFrames(frames=[f.image for f in frames], K=frames[0].K, camera_height=frames[0].camera_height,
                      normal_ref=np.array([0.0, -1.0, 0.0]), poses=np.stack([f.pose for f in frames]),
                      name=f"kitti-like at {speed_m} m a frame")


@pytest.fixture(scope="module")
def creeping() -> ClipFrames:
    return _clip(0.1, 31)


def test_every_frame_is_a_keyframe_at_driving_speed() -> None:
    clip = _clip(1.0, 8)
    assert select_keyframes(clip.frames) == list(range(8))


def test_a_creeping_camera_gets_keyframes_a_baseline_apart(creeping: ClipFrames) -> None:
    keys = select_keyframes(creeping.frames)
    gaps = np.diff(keys)
    assert keys[0] == 0 and (gaps >= 2).all() and (gaps <= KeyframeConfig().max_gap).all()
    baselines = np.linalg.norm(np.diff(creeping.poses[keys][:, :3, 3], axis=0), axis=1)
    assert np.median(baselines) > 0.3  # metres between keyframes, against 0.1 between frames


def test_a_still_camera_gets_a_keyframe_every_max_gap_frames(creeping: ClipFrames) -> None:
    still = [creeping.frames[0]] * 7
    assert select_keyframes(still, KeyframeConfig(max_gap=3)) == [0, 3, 6]


def test_keyframes_turn_a_refused_creeping_clip_into_usable_triplets(creeping: ClipFrames) -> None:
    every_frame = SourceConfig(pose_mode=PoseMode.estimated, keyframes=None)
    with pytest.raises(StaticClipError, match="0 training"):
        TripletSource([creeping], (640, 192), every_frame)
    source = TripletSource([creeping], (640, 192), SourceConfig(pose_mode=PoseMode.estimated))
    report = source.report["clips"][0]
    assert report["keyframes"] < report["frames"] and source.train and source.heldout
    refs = source.train + source.heldout
    assert all(r.prev < r.target < r.next for r in refs)
    train_frames = {i for r in source.train for i in range(r.prev, r.next + 1)}
    held_frames = {i for r in source.heldout for i in range(r.prev, r.next + 1)}
    assert not train_frames & held_frames  # disjoint in the clip's frames, not only among keyframes
    # the batch's poses are the estimated keyframe poses, metric to within 15 % of the truth
    batch = source.batch_of(refs)
    for b, r in enumerate(refs):
        true = np.linalg.norm((np.linalg.inv(creeping.poses[r.next]) @ creeping.poses[r.target])[:3, 3])
        est = float(np.linalg.norm(batch.poses[b, 1, :3, 3].numpy()))
        assert abs(est - true) < 0.15 * true
    poses, keys = source.camera_poses(), set(select_keyframes(creeping.frames))
    assert all(np.isnan(poses[i]).all() == (i not in keys) for i in range(len(creeping.frames)))


def test_given_poses_of_a_creeping_camera_pass_the_motion_gate_between_keyframes(creeping: ClipFrames) -> None:
    with pytest.raises(StaticClipError, match="0 moving"):  # a few centimetres a frame: static
        TripletSource([creeping], (640, 192), SourceConfig(pose_mode=PoseMode.given, keyframes=None))
    source = TripletSource([creeping], (640, 192), SourceConfig(pose_mode=PoseMode.given))
    assert source.report["clips"][0]["moving"] > 0 and source.train and source.heldout


def test_a_clip_without_motion_adds_no_triplet_and_does_not_stop_the_others(creeping: ClipFrames) -> None:
    still = dataclasses.replace(creeping, frames=[creeping.frames[0]] * 6, poses=None, name="still")
    cfg = SourceConfig(pose_mode=PoseMode.estimated)
    with pytest.raises(StaticClipError, match="still: 0 triplets"):  # one keyframe: no pair to estimate
        TripletSource([still], (640, 192), cfg)
    source = TripletSource([still, creeping], (640, 192), cfg)
    assert source.report["clips"][0]["keyframes"] == 1 and source.train and all(r.clip == 1 for r in source.train)
