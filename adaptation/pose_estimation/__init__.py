"""Metric relative poses from two-view geometry and the road plane (numpy + OpenCV).

For clips that come without poses. Per consecutive pair of frames ``(k, k+1)``:

1. **Tracks**: Shi-Tomasi corners on the whole frame plus extra, lower-quality corners in
   the lower road trapezoid (road texture is weak; the plane needs points there), tracked
   into frame ``k+1`` with pyramidal Lucas-Kanade and kept only if the backward track
   returns within ``fb_max_error_px``.
2. **Rotation and translation direction**: ``cv2.findEssentialMat`` (USAC with local
   optimisation and a final fit on all inliers, threshold in px at native resolution) and
   ``cv2.recoverPose`` (cheirality). OpenCV's ``(R, t)`` map a point of the first camera
   into the second, ``P_{k+1} = R P_k + t``, which is exactly the project's relative pose
   target -> source with target ``k`` and source ``k+1``.
3. **Metric scale from the road**: essential-matrix inliers in the road trapezoid are
   triangulated with ``|t| = 1``; a vectorised three-point RANSAC keeps only plane
   hypotheses whose up normal lies within ``max_normal_angle_deg`` of the mounting normal.
   That sparse plane (and a log grid of heights with the mounting normal, for roads with
   too few corners) seeds a dense refinement: the road trapezoid of frame k is aligned to
   frame k+1 through the plane homography ``H = K (R - t m^T) K^-1``, ``m = n / h``
   (Gauss-Newton on m plus gain/bias, Tukey weights, coarse to fine), which uses every
   textured road pixel instead of ~100 corners. The fitted height ``h`` is in units of
   ``|t|``; ``scale = camera_height / h`` metres per unit.
4. **Quality test**: enough tracks, enough parallax (a static pair fails with reason
   ``"static"``), enough inliers and inlier ratio, enough road points, road normal within
   tolerance of the mounting normal, plausible rotation and speed. A pair that fails is
   returned with ``ok=False`` and a ``reason``; :func:`estimate_poses` bridges it with the
   nearest good pair's motion (constant velocity) and flags it.

Convention:
    ``docs/METHOD.md``. OpenCV camera frame (x right, y down, z forward), pixel centres
    at integer coordinates, K in pixels of the given frames. Road normal ``n`` is unit and
    points UP (a level camera has ``n = [0, -1, 0]``); the road plane is ``n . P + h_c = 0``.
    Relative pose of a pair: ``T`` (4, 4) with ``P_{k+1} = R P_k + t`` (t in metres).
    Clip poses: camera-to-world (4, 4); ``T_w_{k+1} = T_w_k @ inv(T_k)``, equivalently
    ``T_k = inv(T_w_{k+1}) @ T_w_k``. Frame 0 is the world frame.

Example:
    >>> import numpy as np
    >>> cfg = PoseEstimationConfig()
    >>> blank = np.zeros((96, 320, 3), np.uint8)
    >>> K = np.array([[200.0, 0, 160], [0, 200.0, 48], [0, 0, 1]])
    >>> est = estimate_pair(blank, blank, K, 1.65, np.array([0.0, -1.0, 0.0]), cfg)
    >>> est.ok, est.reason, est.T.shape
    (False, 'textureless', (4, 4))
"""

from adaptation.pose_estimation.config import EstimatedPoses, PairEstimate, PoseEstimationConfig
from adaptation.pose_estimation.estimate import estimate_pair, estimate_poses, road_plane_from_pose

__all__ = [
    "EstimatedPoses",
    "PairEstimate",
    "PoseEstimationConfig",
    "estimate_pair",
    "estimate_poses",
    "road_plane_from_pose",
]
