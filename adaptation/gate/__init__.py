"""Acceptance gate: may an adapted candidate replace its parent on this camera?

Depth ``d = h_c / (gamma - n . r)`` is unchanged when the normal tilts and gamma
re-expresses itself (``gamma' = gamma + (n' - n) . r``, METHOD.md identity 5), so a
photometric comparison alone cannot see a candidate that moved its road plane. The gate
therefore scores geometry as well. Both networks run on the same held-out triplets with
the same fixed poses (given or estimated; never a co-trained PoseNet, which would favour
the candidate), and the candidate passes only if every check below passes. Each check is
reported with its number and its threshold (:class:`GateCheck`).

==========================  ==========================================================================
check                       passes when
==========================  ==========================================================================
``finite_weights``          no parameter or buffer of the candidate holds NaN / inf (value: count)
``weights_changed``         at least one tensor differs from the parent's (value: count); a candidate
                            bitwise identical to its parent had no applied step and is no new version
``finite_outputs``          every held-out gamma / normal and the photometric error are finite
``photometric``             relative gain ``(e_parent - e_cand) / e_parent > margin`` (strict: ties
                            fail); ``e`` is the depth-path min-reprojection error of ``L_photo``
                            (:func:`adaptation.step.photometric_maps`, one forward, no_grad, fixed
                            seed) averaged over the pixels that *both* networks' masks keep (in-image,
                            auto-masked: :func:`common_mask_errors`; its share is reported)
``reference_photometric``   with a reference (held-out triplets of the jobs that made the parent,
                            :func:`reference_batch`): the candidate's error there, on the common mask,
                            at most ``reference_margin`` above the parent's (relative); else skipped
``normal``                  predicted normal within ``max_normal_deg`` of ``heldout.normal_ref``
``plane_height``            road plane: depth from the predicted gamma and normal, road ROI pixels
                            back-projected, RANSAC plane; its camera height over
                            ``heldout.camera_height`` within ``1 +- height_tolerance`` and no more
                            than ``height_worsening`` further from 1 than the parent's
``plane_normal``            that RANSAC plane's normal within ``plane_normal_tolerance_deg`` of the
                            normal head's prediction (or no further than the parent's, if it is over)
``road_gamma_flat``         median over ROI pixels of ``max(|dg/du| f_x, |dg/dv| f_y)`` (the local
                            tilt of the road surface implied by gamma, about radians; central
                            differences over +-W/32 px) below ``max_road_gamma_gradient`` (or no
                            higher than the parent's, if it is over: a candidate is not refused for
                            what production already does, measured on a creeping kitti-like drive
                            where the base sits at 0.37 and a better candidate at 0.26)
``canary_gamma``            canary gamma Abs Diff <= parent's ``* (1 + canary_margin) + floor``
``canary_depth``            canary depth Abs Rel <= parent's ``* (1 + canary_depth_margin) + floor``
==========================  ==========================================================================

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
at the parent's nominal input size (:func:`models.config.input_size` of its config) through the one
prediction pipeline (:func:`models.predict.predict_batch`, once per network: gamma at the
ground truth's resolution, depth in closed form) and are scored as the evaluation protocol of
:mod:`adaptation.evaluation.evaluate` scores (direct path, 80 m cap).

Convention:
    METHOD.md: ``n`` up, ``gamma = h / d``, road gamma 0, z-depth, OpenCV camera frame.
    The road region of interest is :data:`models.road_region.GATE_ROAD_REGION` (lower centre
    of the model input, where the road is almost always visible).

Example:
    >>> cfg = GateConfig()
    >>> cfg.margin > 0, cfg.max_normal_deg <= 5.0
    (True, True)
"""

from adaptation.gate.canary import CANARY_PATH, Canary, canary_scores, load_canary
from adaptation.gate.config import CHECK_NAMES, GateConfig
from adaptation.gate.evaluate import (
    GateCheck,
    GateResult,
    evaluate_gate,
    no_worse_than,
    nonfinite_tensors,
    plane_height_allowed,
)
from adaptation.gate.photometric_score import common_mask_errors
from adaptation.gate.reference import reference_batch
from adaptation.gate.road_geometry import road_geometry

__all__ = [
    "CANARY_PATH",
    "CHECK_NAMES",
    "Canary",
    "GateCheck",
    "GateConfig",
    "GateResult",
    "canary_scores",
    "common_mask_errors",
    "evaluate_gate",
    "load_canary",
    "no_worse_than",
    "nonfinite_tensors",
    "plane_height_allowed",
    "reference_batch",
    "road_geometry",
]
