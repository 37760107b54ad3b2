"""The gate's thresholds (:class:`GateConfig`), its checks' names and the road region it reads."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["CHECK_NAMES", "GateConfig"]

CHECK_NAMES = (
    "finite_weights", "weights_changed", "finite_outputs", "photometric", "reference_photometric", "normal",
    "plane_height", "plane_normal", "road_gamma_flat", "canary_gamma", "canary_depth",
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
        reference_margin: largest relative rise of the photometric error on the camera's
            reference triplets (held-out triplets of the jobs that made production, kept
            across jobs; :func:`adaptation.gate.reference_batch`) over the parent's: ``(e_cand
            - e_parent) / e_parent <= reference_margin``. The held-out gain is scored on the new
            clip's road alone; a candidate that wins there by forgetting the road production was
            adapted on loses here. Skipped (passing) when the gate is given no reference. Default
            ``inf``: recorded in every report, never a refusal. Measured on three 10-job chains
            (``benchmarks/results/adaptation-chain-reference/``): the change has no rank
            correlation with the ground-truth depth and gamma changes (Spearman -0.04 and -0.18,
            27 candidates), only with the road normal's (+0.47); 9 of the 11 accepted candidates that ground truth calls
            worse got *better* on the reference, and a margin of 0 would refuse 2 of those 11 and
            4 of the 7 good ones. From the shipped base (``adaptation-chain-shipped-base/``) it
            ranks weakly the right way (Spearman +0.22 depth, +0.32 gamma, +0.23 normal, not
            significant at 27), and a margin of 0 would refuse 3 of 11 worse and 3 of 8 others.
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
            across the road already tilts the plane by 2.9 degrees. A parent already over it
            holds the candidate to its own value instead (not worse than production).
        max_road_gamma_gradient: largest median (over ROI pixels, worst frame) of
            ``max(|dg/du| f_x, |dg/dv| f_y)``: gamma's change per unit of ray slope, i.e. the
            local tilt of the predicted road surface relative to the predicted plane, about in
            radians. 0.18 (about 10 degrees): the base sits near 0.05 from prediction noise at
            128 and 320 px wide; a 14-degree roll makes it 0.24, a 1.3x height 0.23. A parent
            already over it holds the candidate to its own value instead.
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
    reference_margin: float = math.inf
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
        if not (self.reference_margin >= 0):  # inf allowed: record the reference score, never refuse on it
            raise ValueError(f"GateConfig.reference_margin: must be >= 0, got {self.reference_margin}")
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
