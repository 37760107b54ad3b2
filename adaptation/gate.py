"""Acceptance gate: may an adapted candidate replace its parent on this camera?

Depth ``d = h_c / (gamma - n . r)`` is unchanged when the normal tilts and gamma
re-expresses itself (``gamma' = gamma + (n' - n) . r``, METHOD.md identity 5), so a
photometric comparison alone cannot see a candidate that moved its road plane. The gate
therefore scores geometry as well. Both networks run on the same held-out triplets with
the same fixed poses (given or estimated; never a co-trained PoseNet, which would favour
the candidate), and the candidate passes only if every check below passes. Each check is
reported with its number and its threshold (:class:`GateCheck`).

=====================  ==========================================================================
check                  passes when
=====================  ==========================================================================
``finite_weights``     no parameter or buffer of the candidate holds NaN / inf (value: count)
``weights_changed``    at least one tensor differs from the parent's (value: count); a candidate
                       bitwise identical to its parent had no applied step and is no new version
``finite_outputs``     every held-out gamma / normal and the photometric error are finite
``photometric``        relative gain ``(e_parent - e_cand) / e_parent > margin`` (strict: ties
                       fail); ``e`` is the depth-path min-reprojection error of ``L_photo``
                       (:func:`adaptation.step.photometric_maps`, one forward, no_grad, fixed
                       seed) averaged over the pixels that *both* networks' masks keep (in-image,
                       auto-masked: :func:`common_mask_errors`; its share is reported)
``normal``             predicted normal within ``max_normal_deg`` of ``heldout.normal_ref``
``plane_height``       road plane: depth from the predicted gamma and normal, road ROI pixels
                       back-projected, RANSAC plane; its camera height over
                       ``heldout.camera_height`` within ``1 +- height_tolerance`` and no more
                       than ``height_worsening`` further from 1 than the parent's
``plane_normal``       that RANSAC plane's normal within ``plane_normal_tolerance_deg`` of the
                       normal head's prediction
``road_gamma_flat``    median over ROI pixels of ``max(|dg/du| f_x, |dg/dv| f_y)`` (the local
                       tilt of the road surface implied by gamma, about radians; central
                       differences over +-W/32 px) below ``max_road_gamma_gradient``
``canary_gamma``       canary gamma Abs Diff <= parent's ``* (1 + canary_margin) + floor``
``canary_depth``       canary depth Abs Rel <= parent's ``* (1 + canary_depth_margin) + floor``
=====================  ==========================================================================

Each geometric number is the median over the held-out frames where it was measured, and a
check fails when fewer than half were (:func:`_robust`): one frame with a truck, the bonnet or a
hill crest in the road region neither rejects a good candidate nor, alone, passes a bad one.

What each geometric check sees (all at the held-out input size):

- A tilted normal with compensating gamma keeps the depth, hence the back-projected road
  points, hence the RANSAC plane: ``plane_normal`` sees the angle between that plane and the
  tilted normal head, ``normal`` sees it against the mounting, and the re-expressed road
  gamma is a ramp ``(n' - n) . r`` that ``road_gamma_flat`` sees.
- A road predicted floating or sunk (implied camera height ``k h_c``) scales the points:
  ``plane_height`` sees ``k``; its road gamma is the ramp ``(1 - 1/k)(-n . r)``.
- A constant gamma ``c`` is the plane ``(n - c e_z) . P + h_c = 0``, tilted by ``atan(c)``.
- A road flat at gamma 0 but objects wrong (gamma zero, halved, blurred) keeps the plane
  checks happy; the photometric error and the canary see it.

The canary (:func:`load_canary`) is a fixed set of synthetic frames with exact ground truth
shipped in the package (``adaptation/canary/canary.npz``, made by
``scripts/make_canary.py``) from the base model's training domains. Both networks run on it
at the parent's nominal input size (``model.config.width x height``) through the one
prediction pipeline (:func:`models.predict.predict_batch`, once per network: gamma at the
ground truth's resolution, depth in closed form) and are scored as the evaluation protocol of
:mod:`adaptation.evaluation.evaluate` scores (direct path, 80 m cap).

Convention:
    METHOD.md: ``n`` up, ``gamma = h / d``, road gamma 0, z-depth, OpenCV camera frame.
    The road region of interest is the lower trapezoid :data:`ROAD_ROI` of
    :func:`models.ransac.lower_trapezoid_roi` (lower centre of the model input, where the
    road is almost always visible).

Example:
    >>> cfg = GateConfig()
    >>> cfg.margin > 0, cfg.max_normal_deg <= 5.0
    (True, True)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from adaptation.batch import TripletBatch
from models.camera import PinholeCamera
from adaptation.losses import LossConfig
from adaptation.evaluation.metrics import DEPTH_CAP, depth_metrics, evaluation_mask, gamma_metrics, mean_metrics
from models.ransac import fit_road_plane, lower_trapezoid_roi, pixel_points
from adaptation.losses import PathError, masked_mean
from adaptation.step import photometric_maps
from models.checks import GeometryInputError
from models.geometry import DEFAULT_MAX_DEPTH, depth_from_gamma
from models.predict import predict_batch
from models.runtime import TorchRuntime

__all__ = [
    "CANARY_PATH",
    "CHECK_NAMES",
    "Canary",
    "GateCheck",
    "GateConfig",
    "GateResult",
    "ROAD_ROI",
    "canary_scores",
    "evaluate_gate",
    "load_canary",
    "nonfinite_tensors",
    "road_geometry",
]

ROAD_ROI: dict[str, float] = {"top": 0.6, "top_width": 0.3, "bottom_width": 0.7}
"""Keyword arguments of :func:`models.ransac.lower_trapezoid_roi` for the road region:
rows from 0.6 H down, 0.3 W wide at the top widening to 0.7 W at the bottom, centred. Within
~20 m on a level KITTI-like camera, a few metres ahead on a 12-degree-pitched one; narrower
than the paper's GT trapezoid to keep most curbs, sidewalks and parked cars out."""

CANARY_PATH = Path(__file__).resolve().parent / "canary" / "canary.npz"
"""The shipped canary (``scripts/make_canary.py``)."""

CHECK_NAMES = (
    "finite_weights", "weights_changed", "finite_outputs", "photometric", "normal", "plane_height",
    "plane_normal", "road_gamma_flat", "canary_gamma", "canary_depth",
)
"""Every check, in report order."""


@dataclass(frozen=True)
class GateConfig:
    """Thresholds of the gate (defaults measured on the shipped base; see docs/BENCHMARKS.md
    and tests/adaptation/test_gate.py for the numbers they were chosen against).

    Args:
        margin: required relative photometric gain, strict (0.005: the candidate's held-out
            photometric error must be more than 0.5 % below the parent's). Positive by default
            so that a tie (a candidate that moved nothing the photometric loss can see, e.g. a
            re-expressed plane) fails; 0.5 % is well above the run-to-run noise of the fixed-seed
            score (exactly 0 on identical weights) and far below what a real adaptation gains
            (tens of percent on a new camera). Negative values tolerate a loss.
        max_normal_deg: largest angle (degrees) between the predicted normal and the mounting
            normal on any held-out frame. 5 degrees is the paper's L_norm hinge; suspension
            motion is ~0.5 degrees, and each degree costs ~0.017 of road gamma at every depth.
        height_tolerance: largest ``|h_fit / h_c - 1|`` of the RANSAC road plane fit to the
            predicted road points. 0.1: the base model's worst frame is within a few percent
            (speed bumps and camber in the ROI), while a wrong metric scale (depth 1.3x) is 0.3.
        height_worsening: largest rise of ``|h_fit / h_c - 1|`` over the parent's (0.05): a
            candidate that moves its road from 1.01 to 1.09 x the camera height is within the
            tolerance but has lost most of the parent's metric scale.
        plane_normal_tolerance_deg: largest angle (degrees) between that RANSAC plane and the
            normal head. 2.5 degrees: the base is within about 1 degree; a gamma constant 0.05
            across the road already tilts the plane by 2.9 degrees.
        max_road_gamma_gradient: largest median (over ROI pixels, worst frame) of
            ``max(|dg/du| f_x, |dg/dv| f_y)``: gamma's change per unit of ray slope, i.e. the
            local tilt of the predicted road surface relative to the predicted plane, about in
            radians. 0.18 (about 10 degrees): the base sits near 0.05 from prediction noise at
            128 and 320 px wide; a 14-degree roll makes it 0.24, a 1.3x height 0.23.
        canary_margin: allowed relative rise of the canary gamma Abs Diff over the parent's
            (limit ``parent * (1 + canary_margin) + floor``). 5.0 (six times the parent's
            error): the canary's cameras are the base's training rigs, not the adapted
            camera, and a genuine adaptation specialises the model to its own camera.
            Measured: 20-100 given-pose steps on the held-out 12-degree-pitched
            ``low-pitched-bumpy`` rig raise the canary gamma Abs Diff 1.7-1.8x, learned poses
            there 3.8x (ground truth on that camera: gamma 0.0056 -> 0.0039, depth Abs Rel
            1.82 -> 0.13, better), KITTI 1.3-1.5x; a gamma of zero everywhere raises it 6.6x
            and a constant gamma 6.9x. Every collapse of tests/adaptation/test_gate.py also
            fails a check that looks at the camera's own frames (photometric, plane,
            flatness, finiteness), so the canary is the last guard against collapse and gross
            forgetting, not a test of camera specialisation.
        canary_depth_margin: the same for the canary depth Abs Rel, looser: 5.0 (six times the
            parent's). Depth on the canary's far pixels is ``h_c / (gamma - n . r)`` with a
            small denominator, so it swings with the adapted camera's normal: given-pose
            adaptation on real KITTI 04 (100 steps, ground-truth gamma 0.029 -> 0.018, depth
            0.213 -> 0.155, both better) raised it 5.3x while the canary gamma rose 1.5x;
            collapses raise it 7-16x.
        canary_gamma_floor: absolute slack added to the canary gamma limit (0.001, a tenth of
            the 0.01 gamma tolerance), so a parent with a tiny error does not make the limit
            unreachable.
        canary_depth_floor: absolute slack added to the canary depth Abs Rel limit (0.005).
        ransac_iterations: RANSAC hypotheses per frame (2000 suffice: the road is most of the
            ROI; the paper's 10,000 are for sparse LiDAR).
        ransac_threshold: inlier distance as a fraction of the camera height (0.01: 1.65 cm on
            a KITTI camera, close to the paper's 0.01 m, and invariant to the metric scale so
            that a scaled road is fitted as well as a true one).
        road_max_depth: road points farther than this (m) are left out of the fit.
        min_road_points: fewer usable ROI points on a frame than this fails the plane checks.
        seed: seed of the auto-mask tie noise and of RANSAC (both networks get the same).
    """

    margin: float = 0.005
    max_normal_deg: float = 5.0
    height_tolerance: float = 0.10
    height_worsening: float = 0.05
    plane_normal_tolerance_deg: float = 2.5
    max_road_gamma_gradient: float = 0.18
    canary_margin: float = 5.0
    canary_depth_margin: float = 5.0
    canary_gamma_floor: float = 0.001
    canary_depth_floor: float = 0.005
    ransac_iterations: int = 2000
    ransac_threshold: float = 0.01
    road_max_depth: float = 40.0
    min_road_points: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        if not (-1.0 <= self.margin < 1.0):
            raise ValueError(f"GateConfig.margin: must be in [-1, 1), got {self.margin}")
        if not (0 < self.max_normal_deg <= 180):
            raise ValueError(f"GateConfig.max_normal_deg: must be in (0, 180], got {self.max_normal_deg}")
        if not (0 < self.plane_normal_tolerance_deg <= 90):
            raise ValueError(
                f"GateConfig.plane_normal_tolerance_deg: must be in (0, 90], got {self.plane_normal_tolerance_deg}")
        for name in ("height_tolerance", "max_road_gamma_gradient", "ransac_threshold", "road_max_depth"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GateConfig.{name}: must be a finite number > 0, got {value}")
        for name in ("canary_margin", "canary_depth_margin", "canary_gamma_floor", "canary_depth_floor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GateConfig.{name}: must be a finite number >= 0, got {value}")
        if self.ransac_iterations < 1 or self.min_road_points < 3:
            raise ValueError(
                f"GateConfig.ransac_iterations/min_road_points: must be >= 1 / >= 3, "
                f"got {self.ransac_iterations} / {self.min_road_points}")


@dataclass(frozen=True)
class GateCheck:
    """One check: what was measured, against what, and whether it passed.

    Attributes:
        name: one of :data:`CHECK_NAMES`.
        value: the candidate's number (None where it could not be measured).
        threshold: the limit it was held to (None where the check has none).
        passed: whether the check passed (a skipped check passes and says so in ``detail``).
        detail: one line for humans, with the parent's number where there is one.
    """

    name: str
    value: float | None
    threshold: float | None
    passed: bool
    detail: str

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "value": _json_float(self.value), "threshold": _json_float(self.threshold),
                "passed": self.passed, "detail": self.detail}


@dataclass(frozen=True)
class GateResult:
    """The gate's decision.

    Attributes:
        passed: every check passed.
        checks: every check, in :data:`CHECK_NAMES` order.
        reasons: the ``detail`` of each failed check, in the same order.
        metrics: parent and candidate numbers (``parent_*``, ``candidate_*``), counts.
    """

    passed: bool
    checks: tuple[GateCheck, ...]
    reasons: tuple[str, ...]
    metrics: dict[str, float | int | None] = field(default_factory=dict)

    def check(self, name: str) -> GateCheck:
        """The check called ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no gate check {name!r}; known: {[c.name for c in self.checks]}")

    @property
    def failed(self) -> tuple[str, ...]:
        """Names of the failed checks."""
        return tuple(c.name for c in self.checks if not c.passed)

    def as_dict(self) -> dict[str, object]:
        """JSON-safe dict: non-finite floats become None."""
        return {
            "passed": self.passed,
            "checks": [c.as_dict() for c in self.checks],
            "reasons": list(self.reasons),
            "metrics": {k: _json_float(v) for k, v in self.metrics.items()},
        }


@dataclass(frozen=True)
class Canary:
    """Synthetic frames with exact ground truth (see ``scripts/make_canary.py``).

    Attributes:
        images: ``(N, H, W, 3)`` uint8 RGB.
        gamma: ``(N, H, W)`` float32 ground-truth gamma (0 where not valid).
        depth: ``(N, H, W)`` float32 z-depth (m, 0 where not valid).
        valid: ``(N, H, W)`` bool.
        K: ``(N, 3, 3)`` intrinsics at ``(W, H)``.
        camera_height: ``(N,)`` m.
        normal: ``(N, 3)`` exact road normals (camera frame, up).
        domains: ``N`` synthetic domain names.
    """

    images: np.ndarray
    gamma: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    K: np.ndarray
    camera_height: np.ndarray
    normal: np.ndarray
    domains: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.images.shape[0])


@dataclass(frozen=True)
class _RoadGeometry:
    """Each number the median over the held-out frames where it was measured (:func:`_robust`)."""

    normal_deg: float  # vs normal_ref
    height_ratio: float  # RANSAC plane's camera height / h_c
    plane_normal_deg: float  # RANSAC plane vs normal head
    gamma_gradient: float  # per frame: the median over ROI pixels
    road_points: int  # usable ROI points on a frame (median)
    measured_frames: int  # frames with a plane fit


def _json_float(v: object) -> object:
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def nonfinite_tensors(model: torch.nn.Module) -> list[str]:
    """Names of floating parameters and buffers that hold NaN or inf."""
    named = list(model.named_parameters()) + list(model.named_buffers())
    return [n for n, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())]


def _changed_tensors(candidate: torch.nn.Module, parent: torch.nn.Module) -> int:
    """How many state tensors differ (any key, shape, dtype or bit); every one if the keys differ."""
    if candidate is parent:
        return 0
    a, b = candidate.state_dict(), parent.state_dict()
    if a.keys() != b.keys():
        return max(len(a), len(b))
    changed = 0
    for k, t in a.items():
        u = b[k]
        if t.shape != u.shape or t.dtype != u.dtype or not torch.equal(t.detach().cpu(), u.detach().cpu()):
            changed += 1
    return changed


@functools.lru_cache(maxsize=4)
def load_canary(path: str | Path | None = None) -> Canary:
    """The shipped canary (or the one at ``path``), cached.

    Raises:
        FileNotFoundError: if the file is missing (the package was installed without its data).
    """
    with np.load(Path(path) if path is not None else CANARY_PATH) as z:
        valid = z["valid"].astype(bool)
        return Canary(
            images=z["image"].astype(np.uint8),
            gamma=np.where(valid, z["gamma"].astype(np.float32), 0.0).astype(np.float32),
            depth=np.where(valid, z["depth"].astype(np.float32), 0.0).astype(np.float32),
            valid=valid,
            K=z["K"].astype(np.float64),
            camera_height=z["camera_height"].astype(np.float64),
            normal=z["normal"].astype(np.float64),
            domains=tuple(str(d) for d in z["domain"]),
        )


def _input_size(model: torch.nn.Module, fallback: tuple[int, int]) -> tuple[int, int]:
    """``(width, height)`` the model was trained at (its ``config``), else ``fallback``."""
    cfg = getattr(model, "config", None)
    w, h = getattr(cfg, "width", None), getattr(cfg, "height", None)
    return (int(w), int(h)) if isinstance(w, int) and isinstance(h, int) else fallback


def _run(model: torch.nn.Module, fn):
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            return fn()
    finally:
        model.train(was_training)


def canary_scores(model: torch.nn.Module, canary: Canary, size: tuple[int, int]) -> tuple[float, float]:
    """Mean over canary frames of gamma Abs Diff and metric depth Abs Rel (80 m cap), through the
    one prediction pipeline (:func:`models.predict.predict_batch`: one forward of every frame at
    ``size``, maps at the frames' size, depth in closed form) and scored as
    :mod:`adaptation.evaluation.evaluate` scores (a pixel left without depth counts as far).

    Args:
        model: GfM-like (``model(image) -> GfMOutput``, with a ``config``).
        canary: frames with ground truth.
        size: model input ``(width, height)``.

    Returns:
        ``(gamma_abs_diff, depth_abs_rel)``; NaN when the outputs are not finite.
    """
    H, W = canary.images.shape[1:3]
    cameras = [PinholeCamera(canary.K[i], W, H, float(canary.camera_height[i])) for i in range(len(canary))]
    predictions = predict_batch(TorchRuntime(model), list(canary.images), cameras, input_size=size,
                                output_sizes=[(W, H)] * len(canary))
    if not all(np.isfinite(p.gamma).all() and np.isfinite(p.normal).all() for p in predictions):
        return math.nan, math.nan
    gm, dm = [], []
    for i, p in enumerate(predictions):
        mask = evaluation_mask(canary.depth[i], canary.valid[i], max_depth=DEPTH_CAP)
        gm.append(gamma_metrics(p.gamma, canary.gamma[i], mask))
        dm.append(depth_metrics(np.where(p.valid, p.depth, DEFAULT_MAX_DEPTH), canary.depth[i], mask))
    return float(mean_metrics(gm).abs_diff), float(mean_metrics(dm).abs_rel)


def _gradient_step(width: int) -> int:
    """Half-baseline ``D`` (px) of the gamma gradients: ``W / 32`` (4 px at 128, 10 at 320), so
    that the statistic means the same at every input size and per-pixel prediction noise
    (which a 1-px difference turns into an apparent 7-degree tilt) averages out."""
    return max(1, round(width / 32))


def road_geometry(gamma: torch.Tensor, normal: torch.Tensor, batch: TripletBatch, cfg: GateConfig) -> _RoadGeometry:
    """The geometric numbers of one network's held-out output (see the module docstring).

    Args:
        gamma: ``(B, 1, H, W)`` finite predicted gamma at the batch's size.
        normal: ``(B, 3)`` finite predicted normals (normalised here).
        batch: the held-out triplets (``K``, ``camera_height``, ``normal_ref``).
        cfg: thresholds and RANSAC settings.
    """
    gamma = gamma.detach().float().cpu()
    n = F.normalize(normal.detach().float().cpu(), dim=-1)
    n_ref = batch.normal_ref.detach().float().cpu()
    K = batch.K.detach().float().cpu()
    h_c = batch.camera_height.detach().float().cpu()
    B, _, H, W = gamma.shape
    normal_deg = torch.rad2deg(torch.acos((n * n_ref).sum(-1).clamp(-1.0, 1.0)))
    depth = depth_from_gamma(gamma, K, n, h_c, max_depth=cfg.road_max_depth)
    roi = lower_trapezoid_roi(H, W, **ROAD_ROI)
    D = _gradient_step(W)
    interior = np.zeros((H, W), dtype=bool)
    interior[D:-D, D:-D] = True
    ratios, plane_degs, grads, counts = [], [], [], []
    for b in range(B):
        d = depth.depth[b, 0].numpy().astype(np.float64)
        ok = roi & depth.valid[b, 0].numpy()
        K_b = K[b].numpy().astype(np.float64)
        pts = pixel_points(d, K_b)[ok]
        counts.append(int(pts.shape[0]))
        if pts.shape[0] >= cfg.min_road_points:
            try:
                fit = fit_road_plane(pts, iterations=cfg.ransac_iterations,
                                     threshold=cfg.ransac_threshold * float(h_c[b]), seed=cfg.seed,
                                     up=n_ref[b].numpy().astype(np.float64))
                ratios.append(fit.camera_height / float(h_c[b]))
                cos = abs(float(fit.normal @ n[b].numpy().astype(np.float64)))
                plane_degs.append(math.degrees(math.acos(min(1.0, cos))))
            except GeometryInputError:
                ratios.append(math.nan)
                plane_degs.append(math.nan)
        else:
            ratios.append(math.nan)
            plane_degs.append(math.nan)
        g = gamma[b, 0].numpy().astype(np.float64)
        gu = np.zeros_like(g)
        gv = np.zeros_like(g)
        gu[:, D:-D] = np.abs(g[:, 2 * D:] - g[:, :-2 * D]) / (2 * D) * K_b[0, 0]
        gv[D:-D, :] = np.abs(g[2 * D:, :] - g[:-2 * D, :]) / (2 * D) * K_b[1, 1]
        sel = roi & interior
        grads.append(float(np.median(np.maximum(gu, gv)[sel])) if sel.any() else math.nan)
    return _RoadGeometry(
        normal_deg=_robust(normal_deg.numpy().tolist()),
        height_ratio=_robust(ratios),
        plane_normal_deg=_robust(plane_degs),
        gamma_gradient=_robust(grads),
        road_points=int(np.median(counts)),
        measured_frames=int(np.isfinite(np.asarray(ratios)).sum()),
    )


def _robust(values: list[float]) -> float:
    """The median over the frames where a number was measured, NaN when fewer than half were:
    one frame with a truck, the bonnet or a hill crest in the ROI neither rejects a good candidate
    nor, alone, passes a bad one."""
    arr = np.asarray(values, dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    return float(np.median(finite)) if finite.size and 2 * finite.size >= arr.size else math.nan


@dataclass(frozen=True)
class _Score:
    maps: list[PathError] | None  # the photometric error maps per scale; None: not computable
    finite_outputs: bool
    nonfinite_outputs: int
    geometry: _RoadGeometry | None


def _score(model: torch.nn.Module, batch: TripletBatch, loss_cfg: LossConfig, cfg: GateConfig) -> _Score:
    def forward():
        output = model(batch.target)  # one forward: the photometric maps and the road geometry read it
        # Auto-masking breaks ties with random noise: both networks get the same draw.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            try:
                maps = photometric_maps(output, batch, loss_cfg)
            except GeometryInputError:  # non-finite outputs (e.g. a NaN normal) are refused
                maps = None
        return output, maps

    out, maps = _run(model, forward)
    gamma, normal = out.gamma[0], out.normal
    bad = int((~torch.isfinite(gamma)).sum()) + int((~torch.isfinite(normal)).sum())
    finite = bad == 0 and maps is not None and all(bool(torch.isfinite(m.error[m.valid]).all()) for m in maps)
    geometry = road_geometry(gamma, normal, batch, cfg) if bad == 0 else None
    return _Score(maps=maps, finite_outputs=finite, nonfinite_outputs=bad, geometry=geometry)


def _mask_fraction(maps: list[PathError] | None) -> float | None:
    """Share of the pixels one network's own mask keeps (mean over scales)."""
    return None if maps is None else float(torch.stack([m.valid.float().mean() for m in maps]).mean())


def common_mask_errors(parent: list[PathError] | None, candidate: list[PathError] | None) -> tuple[float, float, float]:
    """``(e_parent, e_candidate, fraction)``: both networks' photometric error, mean over scales of
    the mean over the pixels *both* masks keep (in-image and auto-masked for each), and that
    common mask's share of the pixels. On its own mask a candidate whose warps got worse would
    keep only the pixels where it still beats the unwarped frames, and could lower its mean."""
    if parent is None or candidate is None:
        return math.nan, math.nan, 0.0
    masks = [p.valid & c.valid for p, c in zip(parent, candidate, strict=True)]
    e_par = float(torch.stack([masked_mean(p.error, m) for p, m in zip(parent, masks, strict=True)]).mean())
    e_cand = float(torch.stack([masked_mean(c.error, m) for c, m in zip(candidate, masks, strict=True)]).mean())
    fraction = float(torch.stack([m.float().mean() for m in masks]).mean())
    return (e_par, e_cand, fraction) if fraction > 0 else (math.nan, math.nan, 0.0)


def _fmt(x: float | None, spec: str = ".4f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, spec)


def evaluate_gate(candidate: torch.nn.Module, parent: torch.nn.Module, heldout: TripletBatch,
                  loss_cfg: LossConfig, cfg: GateConfig, canary: Canary | None = None) -> GateResult:
    """Compare ``candidate`` with ``parent``; see the module docstring for every check.

    Args:
        candidate: the adapted network (GfM-like: ``model(image) -> GfMOutput``).
        parent: the network it was adapted from.
        heldout: triplets never trained on, with fixed poses (given or estimated), the
            camera's ``normal_ref`` and ``camera_height``, on the networks' device.
        loss_cfg: the objective whose photometric terms are compared.
        cfg: thresholds.
        canary: frames with ground truth (:func:`load_canary`); None skips the canary checks
            (recorded as skipped, passing).

    Returns:
        :class:`GateResult` with every check, and one reason per failed check.

    Raises:
        GeometryInputError: if ``heldout`` carries no poses.
    """
    if heldout.poses is None:
        raise GeometryInputError("heldout: the gate scores both networks with fixed poses; the batch has none")
    B = int(heldout.frames.shape[0])
    checks: list[GateCheck] = []
    metrics: dict[str, float | int | None] = {"heldout_triplets": B}

    bad = nonfinite_tensors(candidate)
    metrics["nonfinite_tensors"] = len(bad)
    checks.append(GateCheck("finite_weights", float(len(bad)), 0.0, not bad,
                            "all weights finite" if not bad else
                            f"non-finite weights in {len(bad)} tensors (e.g. {bad[0]})"))
    changed = _changed_tensors(candidate, parent)
    metrics["changed_tensors"] = changed
    checks.append(GateCheck("weights_changed", float(changed), 0.0, changed > 0,
                            f"{changed} weight tensors differ from the parent's" if changed else
                            "no applied step: the candidate's weights are bitwise identical to the parent's"))

    par = _score(parent, heldout, loss_cfg, cfg)
    cand = _score(candidate, heldout, loss_cfg, cfg)
    e_par, e_cand, fraction = common_mask_errors(par.maps, cand.maps)
    metrics.update(parent_photometric=e_par, candidate_photometric=e_cand, photometric_mask_fraction=fraction,
                   parent_mask_fraction=_mask_fraction(par.maps), candidate_mask_fraction=_mask_fraction(cand.maps),
                   candidate_nonfinite_outputs=cand.nonfinite_outputs)
    checks.append(GateCheck("finite_outputs", float(cand.nonfinite_outputs), 0.0, cand.finite_outputs,
                            "held-out outputs and photometric error finite" if cand.finite_outputs else
                            f"non-finite outputs on held-out frames ({cand.nonfinite_outputs} values; "
                            f"photometric {_fmt(e_cand)})"))

    gain = (e_par - e_cand) / max(e_par, 1e-12) if math.isfinite(e_par) else math.nan
    metrics["relative_improvement"] = gain
    ok = math.isfinite(gain) and gain > cfg.margin
    checks.append(GateCheck(
        "photometric", gain, cfg.margin, ok,
        f"held-out photometric error {_fmt(e_cand, '.5f')} vs parent {_fmt(e_par, '.5f')} on the {fraction:.1%} of "
        f"pixels both keep: gain {gain:+.2%} {'>' if ok else 'is not above'} the required {cfg.margin:+.2%}"))

    pg, cg = par.geometry, cand.geometry
    for prefix, geo in (("parent", pg), ("candidate", cg)):
        metrics[f"{prefix}_normal_deg"] = None if geo is None else geo.normal_deg
        metrics[f"{prefix}_plane_height_ratio"] = None if geo is None else geo.height_ratio
        metrics[f"{prefix}_plane_normal_deg"] = None if geo is None else geo.plane_normal_deg
        metrics[f"{prefix}_road_gamma_gradient"] = None if geo is None else geo.gamma_gradient
        metrics[f"{prefix}_road_points"] = None if geo is None else geo.road_points
    p = (lambda attr: _fmt(getattr(pg, attr))) if pg is not None else (lambda attr: "n/a")

    if cg is None:
        for name, thr in (("normal", cfg.max_normal_deg), ("plane_height", cfg.height_tolerance),
                          ("plane_normal", cfg.plane_normal_tolerance_deg),
                          ("road_gamma_flat", cfg.max_road_gamma_gradient)):
            checks.append(GateCheck(name, None, thr, False, f"{name}: not measured (non-finite outputs)"))
    else:
        checks.append(GateCheck(
            "normal", cg.normal_deg, cfg.max_normal_deg, cg.normal_deg <= cfg.max_normal_deg,
            f"road normal {cg.normal_deg:.2f} deg from the mounting normal, median over frames "
            f"(max {cfg.max_normal_deg} deg; parent {p('normal_deg')})"))
        hr = cg.height_ratio
        parent_off = abs(pg.height_ratio - 1.0) if pg is not None and math.isfinite(pg.height_ratio) else 0.0
        allowed = min(cfg.height_tolerance, parent_off + cfg.height_worsening)
        ok = math.isfinite(hr) and abs(hr - 1.0) <= allowed
        checks.append(GateCheck(
            "plane_height", hr, allowed, ok,
            f"RANSAC road plane of the predicted road points implies a camera height {_fmt(hr, '.3f')} x the "
            f"configured one, median over {cg.measured_frames} measured frames (allowed +-{allowed:.3f}: at most "
            f"{cfg.height_tolerance} and no more than {cfg.height_worsening} worse than the parent's "
            f"{p('height_ratio')}"
            f"{'' if math.isfinite(hr) else f'; fewer than half the frames measured, median road points {cg.road_points}'})"))
        pn = cg.plane_normal_deg
        ok = math.isfinite(pn) and pn <= cfg.plane_normal_tolerance_deg
        checks.append(GateCheck(
            "plane_normal", pn, cfg.plane_normal_tolerance_deg, ok,
            f"RANSAC road plane {_fmt(pn, '.2f')} deg from the normal head, median over frames "
            f"(max {cfg.plane_normal_tolerance_deg} deg; parent {p('plane_normal_deg')})"))
        gg = cg.gamma_gradient
        ok = math.isfinite(gg) and gg <= cfg.max_road_gamma_gradient
        checks.append(GateCheck(
            "road_gamma_flat", gg, cfg.max_road_gamma_gradient, ok,
            f"road gamma gradient (median of max(|dg/du| fx, |dg/dv| fy) in the road ROI) {_fmt(gg)}, median "
            f"over frames (max {cfg.max_road_gamma_gradient}; parent {p('gamma_gradient')})"))

    if canary is None:
        for name in ("canary_gamma", "canary_depth"):
            checks.append(GateCheck(name, None, None, True, f"{name}: skipped (no canary given)"))
    else:
        size = _input_size(parent, (int(heldout.frames.shape[-1]), int(heldout.frames.shape[-2])))
        pga, pda = canary_scores(parent, canary, size)
        cga, cda = canary_scores(candidate, canary, size)
        metrics.update(parent_canary_gamma_abs_diff=pga, candidate_canary_gamma_abs_diff=cga,
                       parent_canary_depth_abs_rel=pda, candidate_canary_depth_abs_rel=cda,
                       canary_frames=len(canary))
        for name, c, pv, margin, floor, what in (
                ("canary_gamma", cga, pga, cfg.canary_margin, cfg.canary_gamma_floor, "gamma Abs Diff"),
                ("canary_depth", cda, pda, cfg.canary_depth_margin, cfg.canary_depth_floor, "depth Abs Rel")):
            limit = pv * (1.0 + margin) + floor
            ok = math.isfinite(c) and math.isfinite(limit) and c <= limit
            checks.append(GateCheck(
                name, c, limit, ok,
                f"canary {what} {_fmt(c)} vs parent {_fmt(pv)} on {len(canary)} synthetic frames "
                f"(limit {_fmt(limit)} = parent x {1 + margin:g} + {floor:g})"))

    reasons = tuple(c.detail for c in checks if not c.passed)
    return GateResult(passed=not reasons, checks=tuple(checks), reasons=reasons, metrics=metrics)
