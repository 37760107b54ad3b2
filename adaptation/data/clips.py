"""Clips on disk: the gfm clip format (writer and reader), KITTI odometry, image folders and videos.

A gfm clip is a directory::

    clip.json            {"format": "gfm-clip/1", "width", "height", "n_frames", "K" (3x3),
                          "camera_height", optional "normal_ref", "pitch_deg", "roll_deg",
                          "gamma_range" [min, max], "poses" (N x 4x4 camera-to-world),
                          "timestamps" (N), "domain", "provenance" {...}}
    frames/000000.png    ordered RGB frames (stored by OpenCV, i.e. BGR on disk)
    gt/000000.npz        optional ground truth: depth, gamma, height, valid, normal

A plain folder of images (sorted by name) or a video file (any container OpenCV decodes:
``.mp4``, ``.avi``, ...) is a clip too when the caller gives its intrinsics and camera height
(``read_clip(path, intrinsics=..., camera_height=...)``; ``gfm adapt --fx ...``).

Convention:
    Images are (H, W, 3) uint8 RGB, channels-last. K is (3, 3) in pixels of those images,
    pixel centres at integer coordinates. Poses are camera-to-world 4x4 in an OpenCV camera
    frame (x right, y down, z forward). Depth is z-depth in metres, 0 = no measurement.

This module is the public entry (callers import from here); the code lives in one module per
concern: ``validate`` (ClipError, the checks), ``images`` (frame files, videos),
``ground_truth``, ``clip`` (Clip, load_resized), ``gfm_layout`` (this format: write_clip and
its reader), ``kitti``, ``uncalibrated`` (image folders, videos) and ``read`` (read_clip).
"""

from adaptation.data.clip import Clip, load_resized
from adaptation.data.gfm_layout import CLIP_FORMAT, CLIP_JSON_HELP, RenderedFrame, write_clip
from adaptation.data.ground_truth import GroundTruth
from adaptation.data.images import IMAGE_EXTENSIONS, VIDEO_EXTENSIONS, read_rgb, read_video_frames
from adaptation.data.kitti import KITTI_CAMERA_HEIGHT
from adaptation.data.read import clip_layout, read_clip
from adaptation.data.validate import MIN_FRAMES, ClipError

__all__ = [
    "CLIP_FORMAT", "CLIP_JSON_HELP", "IMAGE_EXTENSIONS", "KITTI_CAMERA_HEIGHT", "MIN_FRAMES", "VIDEO_EXTENSIONS",
    "Clip", "ClipError", "GroundTruth", "RenderedFrame",
    "clip_layout", "load_resized", "read_clip", "read_rgb", "read_video_frames", "write_clip",
]
