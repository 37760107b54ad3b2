"""The one triplet source: clips -> motion-gated, pose-checked triplets -> batches.

Every consumer of frame triplets (``gfm train``, ``gfm adapt``, the service worker, the
benchmarks, the gate) builds its batches here. A triplet is three consecutive keyframes
``(prev, target, next)`` of one camera (:class:`TripletRef`, indices of the clip's frames):
``(t-1, t, t+1)`` at driving speed, further apart when the camera creeps.

What a clip goes through, in order:

0. **Keyframes** by parallax (:mod:`adaptation.keyframes`), unless ``SourceConfig.keyframes``
   is None.
1. **Poses** by :class:`PoseMode`: ``given`` (the clip's own camera-to-world poses),
   ``estimated`` (two-view geometry with the metric scale from the road plane and the
   camera height, :mod:`adaptation.pose_estimation`; pairs failing its quality test are
   dropped and counted), or ``learned`` (a PoseNet predicts the poses during training; the
   estimated poses anchor its translation and are the fixed poses the gate scores with).
2. **Motion gate**: both steps of a triplet must move, in the image (mean absolute
   difference of downsampled grey frames) and in the poses (camera-centre step). A static
   clip teaches nothing, or worse collapses the scale.
3. **Held-out split** per clip: the last ``heldout_fraction`` of the usable targets go to
   the gate, and only targets whose frames all precede the first held-out frame train.

Convention:
    Frames are ``(H, W, 3)`` uint8 RGB at native resolution, ``K`` in pixels of those frames.
    Poses are camera-to-world ``(4, 4)``; batches store target->source transforms
    ``T = inv(T_w_src) @ T_w_tgt`` (``P_s = R P_t + t``) for the sources ``[prev, next]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from adaptation.batch import TripletBatch
from adaptation.pose_mode import PoseMode
from adaptation.keyframes import KeyframeConfig, select_keyframes
from adaptation.data.clips import Clip, GroundTruth
from models.camera import mounting_normal, scale_intrinsics
from models.images import resize_rgb
from adaptation.pose_estimation import PoseEstimationConfig, estimate_poses
from models.checks import GeometryInputError
from models.geometry import LEVEL_NORMAL
from models.static_mask import StaticMask

__all__ = [
    "ClipFrames",
    "MotionConfig",
    "PoseMode",
    "SourceConfig",
    "StaticClipError",
    "SupervisedTargets",
    "TripletRef",
    "TripletSource",
    "TripletSplit",
    "frame_motion",
    "keyframe_indices",
    "moving_targets",
    "pose_steps",
    "reference_normal",
    "require_motion",
    "split_heldout",
]

_MOTION_SIZE = (64, 32)
"""Frames are compared at this (width, height): cheap, and insensitive to sensor noise."""


class StaticClipError(GeometryInputError):
    """The frames do not move enough (or give no usable poses) to form the triplets adaptation needs."""


@dataclass(frozen=True)
class MotionConfig:
    """Thresholds of the motion gate.

    Args:
        min_motion: minimum mean |I_t - I_t+1| (intensities in [0, 1]) of a moving step.
        min_translation_m: minimum camera-centre displacement (m) of a moving step.
    """

    min_motion: float = 0.01
    min_translation_m: float = 0.02

    def __post_init__(self) -> None:
        if not (self.min_motion >= 0 and self.min_translation_m >= 0):
            raise ValueError("MotionConfig: thresholds must be >= 0")


@dataclass(frozen=True)
class TripletSplit:
    """Target indices for training and for the held-out gate; no frame is in both."""

    train: list[int]
    heldout: list[int]


@dataclass(frozen=True)
class SupervisedTargets:
    """Ground truth of the target frames of a batch (synthetic clips).

    Attributes:
        gamma: ``(B, 1, H, W)`` ground-truth gamma.
        depth: ``(B, 1, H, W)`` z-depth (m), 0 where invalid.
        valid: ``(B, 1, H, W)`` bool.
        normal: ``(B, 3)`` unit road normal, camera frame, up.
    """

    gamma: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    normal: torch.Tensor


# ----------------------------------------------------------------------------- motion gate
def _grey_small(frame: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, _MOTION_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def frame_motion(frames: Sequence[np.ndarray], static_mask: StaticMask | None = None) -> np.ndarray:
    """Mean absolute difference between consecutive frames, ``(N - 1,)`` in [0, 1], over the
    pixels off the camera's ``static_mask`` (all without one)."""
    small = [_grey_small(f) for f in frames]
    if static_mask is not None:  # the motion of the scene pixels alone
        scene = ~static_mask.mask(*_MOTION_SIZE[::-1])  # never empty: StaticMask covers at most 90 %
        small = [s[scene] for s in small]
    return np.array([float(np.abs(a - b).mean()) for a, b in zip(small[:-1], small[1:])])


def pose_steps(poses: np.ndarray) -> np.ndarray:
    """Camera-centre displacement between consecutive camera-to-world poses, ``(N - 1,)`` m."""
    centres = poses[:, :3, 3]
    return np.linalg.norm(np.diff(centres, axis=0), axis=-1)


def moving_targets(frames: Sequence[np.ndarray], poses: np.ndarray | None, cfg: MotionConfig,
                   static_mask: StaticMask | None = None) -> list[int]:
    """Target indices ``t`` (1..N-2) whose steps ``t-1 -> t`` and ``t -> t+1`` both move (the
    image off the camera's ``static_mask``)."""
    if len(frames) < 3:
        return []
    moving = frame_motion(frames, static_mask) >= cfg.min_motion
    if poses is not None:
        moving &= pose_steps(poses) >= cfg.min_translation_m
    return [t for t in range(1, len(frames) - 1) if moving[t - 1] and moving[t]]


def keyframe_indices(frames: Sequence[np.ndarray], cfg: KeyframeConfig | None,
                     static_mask: StaticMask | None = None) -> list[int]:
    """The frames triplets are built from: ``cfg``'s keyframes, or every frame when None."""
    return list(range(len(frames))) if cfg is None else select_keyframes(frames, cfg, static_mask)


def _image_changes(frames: Sequence[np.ndarray], static_mask: StaticMask | None, motion: MotionConfig) -> bool:
    """Whether the frames change (median frame change at least half the motion gate's): with
    tracked corners that hold still, what a bonnet in view does. Half, because the bonnet takes its
    share off the change too (a quarter of the view: 0.015 -> 0.009 on a synthetic drive)."""
    return len(frames) >= 2 and float(np.median(frame_motion(frames, static_mask))) >= motion.min_motion / 2


def _bonnet_hint(static_mask: StaticMask | None) -> str:
    """What to do about corners that hold still while the frames change (a bonnet in view)."""
    todo = "give the camera a static_mask over it" if static_mask is None else "extend the camera's static_mask over it"
    return f"the frames change but their tracked corners hold still: if the camera sees its own bonnet or a logo, {todo}"


def require_motion(frames: Sequence[np.ndarray], poses: np.ndarray | None, cfg: MotionConfig,
                   min_targets: int = 1, keyframes: KeyframeConfig | None = KeyframeConfig(),
                   static_mask: StaticMask | None = None) -> list[int]:
    """:func:`moving_targets` over the keyframes (the triplet source's default ones), as positions
    among them, raising :class:`StaticClipError` when fewer than ``min_targets``: the check a
    clip passes at upload is the one its triplets pass in the worker (with the camera's
    ``static_mask``)."""
    keys = keyframe_indices(frames, keyframes, static_mask)
    all_frames, frames = frames, [frames[i] for i in keys]
    poses = None if poses is None else np.asarray(poses)[keys]
    targets = moving_targets(frames, poses, cfg, static_mask)
    if len(targets) < min_targets:
        motion = frame_motion(frames, static_mask) if len(frames) >= 2 else np.zeros(0)
        detail = f"median frame change {float(np.median(motion)) if motion.size else 0.0:.4f} (min {cfg.min_motion})"
        if poses is not None and len(poses) >= 2:
            detail += f", median camera step {float(np.median(pose_steps(poses))):.4f} m (min {cfg.min_translation_m} m)"
        if len(frames) < 3 and _image_changes(all_frames, static_mask, cfg):
            detail += f"; {_bonnet_hint(static_mask)}"
        raise StaticClipError(
            f"frames: static clip, {len(targets)} moving triplets of {max(len(frames) - 2, 0)} "
            f"(need {min_targets}); {detail}"
        )
    return targets


def split_heldout(targets: Sequence[int], fraction: float) -> TripletSplit:
    """Hold out the last ``fraction`` of the targets (at least one) and train on the
    targets whose frames ``t-1..t+1`` all come before the first held-out frame, so the
    gate only sees frames the loop never trained on. If that leaves nothing to train on,
    only the last target is held out.

    Raises:
        StaticClipError: too few usable targets for a disjoint split.
    """
    targets = sorted(targets)
    for n_held in (max(1, int(round(len(targets) * fraction))), 1):
        heldout = targets[len(targets) - n_held:]
        train = [t for t in targets[: len(targets) - n_held] if t + 1 < heldout[0] - 1]
        if train:
            return TripletSplit(train=train, heldout=heldout)
    raise StaticClipError(
        f"frames: {len(targets)} usable triplets are too few for a training set and a disjoint "
        "held-out set (need frames for at least 2 non-overlapping triplets)"
    )


# ----------------------------------------------------------------------------- clips in memory
def reference_normal(clip: Clip) -> np.ndarray:
    """A clip's mounting normal ``(3,)``: stated, else from pitch/roll, else a level camera."""
    if clip.normal_ref is not None:
        return np.asarray(clip.normal_ref, dtype=np.float64)
    if clip.pitch_deg is not None or clip.roll_deg is not None:
        return mounting_normal(clip.pitch_deg or 0.0, clip.roll_deg or 0.0)
    return np.asarray(LEVEL_NORMAL)


@dataclass(frozen=True)
class ClipFrames:
    """One camera's clip in memory, at native resolution.

    Attributes:
        frames: ``N`` frames ``(H, W, 3)`` uint8 RGB, all the same size.
        K: ``(3, 3)`` intrinsics of those frames (px).
        camera_height: camera height above the road (m).
        normal_ref: ``(3,)`` mounting normal (camera frame, up).
        poses: ``(N, 4, 4)`` camera-to-world poses (m), or None.
        ground_truth: per-frame ground truth loader (synthetic clips), or None.
        name: for messages.
        static_mask: where the camera sees no scene (its bonnet, a logo), or None.
    """

    frames: Sequence[np.ndarray]
    K: np.ndarray
    camera_height: float
    normal_ref: np.ndarray
    poses: np.ndarray | None = None
    ground_truth: Callable[[int], GroundTruth | None] | None = None
    name: str = "clip"
    static_mask: StaticMask | None = None

    @classmethod
    def from_clip(cls, clip: Clip) -> ClipFrames:
        """Load every frame of a clip on disk."""
        return cls(
            frames=[clip.load_image(i) for i in range(len(clip))], K=np.asarray(clip.K, dtype=np.float64),
            camera_height=float(clip.camera_height), normal_ref=reference_normal(clip), poses=clip.poses,
            ground_truth=clip.load_ground_truth if clip.has_ground_truth else None, name=str(clip.root),
        )

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return int(self.frames[0].shape[1]), int(self.frames[0].shape[0])


@dataclass(frozen=True)
class SourceConfig:
    """How a :class:`TripletSource` turns clips into triplets.

    Args:
        pose_mode: where poses come from (:class:`PoseMode`).
        motion: motion-gate thresholds.
        heldout_fraction: share of each clip's usable targets held out for the gate (the
            last ones); 0 keeps every target for training (base-weight training, no gate).
        max_heldout: cap on held-out triplets (the gate's cost).
        keyframes: which frames form the triplets (:mod:`adaptation.keyframes`: by parallax,
            so a creeping camera still gets a baseline); None: every frame.
        pose_estimation: options of :mod:`adaptation.pose_estimation`.
    """

    pose_mode: PoseMode = PoseMode.estimated
    motion: MotionConfig = field(default_factory=MotionConfig)
    heldout_fraction: float = 0.25
    max_heldout: int = 8
    keyframes: KeyframeConfig | None = field(default_factory=KeyframeConfig)
    pose_estimation: PoseEstimationConfig = field(default_factory=PoseEstimationConfig)

    def __post_init__(self) -> None:
        if self.pose_mode is PoseMode.auto:
            raise ValueError("SourceConfig.pose_mode: auto must be resolved against the clips first (PoseMode.resolve)")
        if not 0 <= self.heldout_fraction < 1:
            raise ValueError(f"SourceConfig.heldout_fraction: must be in [0, 1), got {self.heldout_fraction}")
        if self.max_heldout < 1:
            raise ValueError("SourceConfig.max_heldout: must be >= 1")


@dataclass(frozen=True)
class TripletRef:
    """One triplet: a clip and its three frames' indices in that clip, ``prev < target < next``
    (consecutive keyframes: ``target - 1, target, target + 1`` unless the camera crept)."""

    clip: int
    target: int
    prev: int
    next: int

    @property
    def frames(self) -> tuple[int, int, int]:
        """``(prev, target, next)``: the order of :class:`~adaptation.batch.TripletBatch` frames."""
        return self.prev, self.target, self.next


@dataclass
class _PreparedClip:
    frames: ClipFrames
    keys: list[int]  # the keyframes' indices in the clip
    poses: np.ndarray | None  # (N, 4, 4) camera-to-world of every frame, NaN but at keyframes
    targets: list[int]  # usable targets, as positions in keys: moving, with poses that passed
    report: dict[str, object]

    def ref(self, clip: int, k: int) -> TripletRef:
        """The triplet centred on keyframe ``k`` (a position in ``keys``)."""
        return TripletRef(clip, self.keys[k], self.keys[k - 1], self.keys[k + 1])


def _prepare(clip: ClipFrames, cfg: SourceConfig, progress: Callable[[int, int], None] | None) -> _PreparedClip:
    n = len(clip.frames)
    keys = keyframe_indices(clip.frames, cfg.keyframes, clip.static_mask)
    frames = [clip.frames[i] for i in keys]
    report: dict[str, object] = {"name": clip.name, "frames": n, "keyframes": len(keys),
                                 "triplets": max(len(keys) - 2, 0)}
    if cfg.pose_mode is PoseMode.given and clip.poses is None:
        raise GeometryInputError(f"poses: mode 'given' but clip {clip.name} has no poses (use 'estimated')")
    if len(keys) < 3:  # nothing moved (or no texture): no triplet, and no pair to estimate
        report.update(moving=0, usable=0)
        return _PreparedClip(frames=clip, keys=keys, poses=None, targets=[], report=report)
    if cfg.pose_mode is PoseMode.given:
        key_poses = np.asarray(clip.poses, dtype=np.float64)[keys]
        targets = moving_targets(frames, key_poses, cfg.motion, clip.static_mask)
        report["moving"] = len(targets)
    else:
        w, h = clip.size
        estimated = estimate_poses(frames, clip.K, clip.camera_height, clip.normal_ref, cfg.pose_estimation,
                                   progress=progress, frame_gaps=np.diff(keys),
                                   static_mask=None if clip.static_mask is None else clip.static_mask.mask(h, w))
        key_poses = estimated.poses
        usable = set(estimated.usable_targets())
        moving = moving_targets(frames, key_poses, cfg.motion, clip.static_mask)
        targets = [t for t in moving if t in usable]
        report.update(moving=len(moving), pose_estimation=estimated.summary())
    report["usable"] = len(targets)
    poses = np.full((n, 4, 4), np.nan)
    poses[keys] = key_poses
    return _PreparedClip(frames=clip, keys=keys, poses=poses, targets=targets, report=report)


class TripletSource:
    """Motion-gated, pose-checked triplets of one camera's clips, as batches at a model size.

    Args:
        clips: clips of one camera (each at least 3 frames).
        size: model input (width, height).
        cfg: pose mode, motion gate, held-out split.
        progress: ``progress(done, total)`` during pose estimation (per frame pair).

    Raises:
        StaticClipError: no usable training triplet (or, with a held-out split, no held-out
            triplet), naming why: static frames, failed pose estimates, too short.
        GeometryInputError: ``given`` poses requested for a clip without poses.
    """

    def __init__(self, clips: Sequence[ClipFrames], size: tuple[int, int], cfg: SourceConfig = SourceConfig(),
                 progress: Callable[[int, int], None] | None = None) -> None:
        if not clips:
            raise GeometryInputError("clips: need at least one clip")
        self.size, self.cfg = size, cfg
        self._clips = [_prepare(c, cfg, progress) for c in clips]
        self.train: list[TripletRef] = []
        self.heldout: list[TripletRef] = []
        for ci, clip in enumerate(self._clips):
            targets = clip.targets  # split among keyframes: disjoint there, disjoint in the clip
            if cfg.heldout_fraction == 0:
                self.train += [clip.ref(ci, k) for k in targets]
                continue
            try:
                split = split_heldout(targets, cfg.heldout_fraction)
            except StaticClipError:
                self.train += [clip.ref(ci, k) for k in targets]
                continue
            self.train += [clip.ref(ci, k) for k in split.train]
            self.heldout += [clip.ref(ci, k) for k in split.heldout]
        self.heldout = self.heldout[: cfg.max_heldout]
        if not self.train or (cfg.heldout_fraction > 0 and not self.heldout):
            need = ("at least one of each (a clip needs >= 2 non-overlapping moving triplets whose poses pass the "
                    "quality test)") if cfg.heldout_fraction > 0 else "at least one moving triplet whose poses pass"
            raise StaticClipError(
                f"clips: {len(self.train)} training and {len(self.heldout)} held-out usable triplets "
                f"(poses {cfg.pose_mode.value}); need {need}. Per clip: {self._brief()}{self._static_hint()}"
            )
        self._cache: dict[tuple[int, int], np.ndarray] = {}

    def _brief(self) -> str:
        parts = []
        for c in self._clips:
            r = c.report
            text = f"{r['name']}: {r['triplets']} triplets, {r['moving']} moving, {r['usable']} usable"
            est = r.get("pose_estimation")
            if isinstance(est, dict) and est.get("dropped_reasons"):
                text += f", pose pairs dropped: {est['dropped_reasons']}"
            parts.append(text)
        return "; ".join(parts)

    def _static_hint(self) -> str:
        """What to do when a clip's frames change but its tracked corners hold still (fewer than 3
        keyframes, or most pose pairs dropped as ``static``): most often the camera sees its own
        bonnet. Only a refused source asks, so only then is the frame change measured."""
        for c in self._clips:
            est = c.report.get("pose_estimation")
            dropped = est["dropped_reasons"].get("static", 0) if isinstance(est, dict) else 0
            still = len(c.keys) < 3 or (isinstance(est, dict) and 2 * dropped >= max(est["pairs"], 1))
            if still and _image_changes(c.frames.frames, c.frames.static_mask, self.cfg.motion):
                hint = _bonnet_hint(c.frames.static_mask)
                return f". {hint[0].upper()}{hint[1:]}"
        return ""

    def __len__(self) -> int:
        return len(self.train)

    @property
    def report(self) -> dict[str, object]:
        """What happened to the clips: counts per clip and the split (JSON-safe)."""
        return {"pose_mode": self.cfg.pose_mode.value, "clips": [c.report for c in self._clips],
                "train_triplets": len(self.train), "heldout_triplets": len(self.heldout)}

    def camera_poses(self, clip: int = 0) -> np.ndarray | None:
        """``(N, 4, 4)`` camera-to-world poses the batches of ``clip`` use (given or estimated),
        NaN at frames that are not keyframes."""
        return self._clips[clip].poses

    def _frame(self, ci: int, i: int) -> np.ndarray:
        key = (ci, i)
        if key not in self._cache:
            img = resize_rgb(self._clips[ci].frames.frames[i], *self.size)
            self._cache[key] = img.astype(np.float32).transpose(2, 0, 1) / 255.0
        return self._cache[key]

    def relative_poses(self, ref: TripletRef) -> np.ndarray:
        """``(2, 4, 4)`` rigid transforms target -> ``[prev, next]`` of ``ref`` (m), the poses its
        batch carries (given or estimated: ``P_s^-1 P_t`` of the camera-to-world poses)."""
        P = self._clips[ref.clip].poses
        if P is None:
            raise GeometryInputError(f"clip {ref.clip}: no poses (a PoseNet alone provides them)")
        return np.stack([np.linalg.inv(P[i]) @ P[ref.target] for i in (ref.prev, ref.next)])

    def batch_of(self, refs: Sequence[TripletRef]) -> TripletBatch:
        """The triplets ``refs`` as one :class:`TripletBatch` (in the order given)."""
        frames, Ks, heights, normals, poses = [], [], [], [], []
        for ref in refs:
            clip = self._clips[ref.clip]
            fr = clip.frames
            frames.append(np.stack([self._frame(ref.clip, i) for i in ref.frames]))
            Ks.append(scale_intrinsics(fr.K, fr.size, self.size))
            heights.append(fr.camera_height)
            normals.append(fr.normal_ref)
            if clip.poses is not None:
                poses.append(self.relative_poses(ref))
        B = len(refs)
        masks = [self._clips[ref.clip].frames.static_mask for ref in refs]
        W, H = self.size
        return TripletBatch(
            frames=torch.from_numpy(np.stack(frames)).float(),
            K=torch.from_numpy(np.stack(Ks)).float(),
            camera_height=torch.tensor(heights, dtype=torch.float32),
            normal_ref=torch.from_numpy(np.stack(normals)).float(),
            poses=torch.from_numpy(np.stack(poses)).float() if len(poses) == B else None,
            static_mask=None if all(m is None for m in masks) else torch.from_numpy(np.stack(
                [np.zeros((H, W), bool) if m is None else m.mask(H, W) for m in masks])[:, None]),
        )

    def batch(self, indices: Sequence[int]) -> TripletBatch:
        """Training triplets ``self.train[i] for i in indices`` as one batch."""
        return self.batch_of([self.train[i] for i in indices])

    def heldout_batch(self) -> TripletBatch:
        """Every held-out triplet, for the gate (fixed poses, never a PoseNet's)."""
        if not self.heldout:
            raise StaticClipError("clips: this source has no held-out triplets (heldout_fraction 0)")
        return self.batch_of(self.heldout)

    def target_images(self, indices: Sequence[int]) -> torch.Tensor:
        """The centre frames alone, ``(B, 3, H, W)`` in [0, 1] (supervised steps need no sources)."""
        return torch.from_numpy(np.stack([self._frame(self.train[i].clip, self.train[i].target)
                                          for i in indices])).float()

    def targets(self, indices: Sequence[int]) -> SupervisedTargets:
        """Ground truth of the centre frames (synthetic clips only), at the model size."""
        gammas, depths, valids, normals = [], [], [], []
        for i in indices:
            ref = self.train[i]
            clip = self._clips[ref.clip].frames
            gt = clip.ground_truth(ref.target) if clip.ground_truth is not None else None
            if gt is None or gt.gamma is None or gt.normal is None:
                raise ValueError(f"clip {clip.name} has no gamma ground truth; supervised training needs synthetic clips")
            valid = cv2.resize(gt.valid.astype(np.uint8), self.size, interpolation=cv2.INTER_NEAREST).astype(bool)
            for maps, value in ((gammas, gt.gamma), (depths, gt.depth)):
                value = np.nan_to_num(value.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
                maps.append(np.where(valid, cv2.resize(value, self.size, interpolation=cv2.INTER_NEAREST), 0.0))
            valids.append(valid)
            normals.append(gt.normal)
        return SupervisedTargets(
            gamma=torch.from_numpy(np.stack(gammas))[:, None].float(),
            depth=torch.from_numpy(np.stack(depths))[:, None].float(),
            valid=torch.from_numpy(np.stack(valids))[:, None],
            normal=torch.from_numpy(np.stack(normals)).float(),
        )
