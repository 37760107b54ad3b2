"""The one prediction pipeline: image + camera -> gamma, depth, height, valid, normal.

``gfm predict``, ``gfm eval``, the service's ``POST /v1/infer``, stream inference, the
adaptation gate and the benchmarks all call :func:`predict`; nothing else runs a network
forward for outputs that leave the library.

Steps: resize the RGB image to the model's input size (:func:`models.images.resize_rgb`,
intrinsics scaled with it), one forward pass (finest scale only, channels-last), then at the
output size either

- ``direct`` (GfM): the gamma map, resized bilinearly if the output size differs, and depth
  in closed form ``d = h_c / (gamma - n . r)`` (:func:`models.geometry.depth_from_gamma`)
  with the predicted normal, the given camera height and the intrinsics at the output size;
- ``ransac`` (depth-only baselines, or a GfM's own depth as an ablation): the predicted
  depth, resized on inverse depth, and gamma from the RANSAC road plane of
  :mod:`models.ransac` (normal and camera height are then the fitted ones).

Invalid pixels, one rule: ``valid`` is False where the closed form has no finite positive
depth within ``models.geometry.DEFAULT_MAX_DEPTH`` (sky, horizon, behind the camera) or the
baseline's depth is unusable; there ``depth`` and ``height`` are **NaN**, and ``gamma`` stays
the network's value. So ``height == gamma * depth`` holds bit for bit wherever ``valid`` and
as NaN elsewhere (``np.testing.assert_array_equal`` treats NaNs at the same place as equal).

Example:
    >>> import numpy as np
    >>> from models.camera import PinholeCamera
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> model = GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32))
    >>> cam = PinholeCamera.from_matrix([[60.0, 0, 63.5], [0, 60.0, 31.5], [0, 0, 1]], 128, 64, 1.5)
    >>> p = predict(model, np.zeros((64, 128, 3), np.uint8), cam)
    >>> p.gamma.shape, p.camera.size, bool(np.array_equal(p.height, p.gamma * p.depth, equal_nan=True))
    ((32, 64), (64, 32), True)
"""

from __future__ import annotations

import enum
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models.depth_net import DepthNet
from models.geometry import depth_from_gamma
from models.gfm import GfM
from models.images import check_rgb, image_tensor, resize_rgb
from models.ransac import RANSAC_ITERATIONS, RANSAC_MAX_DEPTH, RANSAC_THRESHOLD, UP, PlaneFit, gamma_from_depth_ransac

__all__ = ["GammaPath", "Prediction", "PredictTimings", "RansacOptions", "for_inference", "predict"]


class GammaPath(str, enum.Enum):
    """How a network's output becomes gamma (see the module docstring)."""

    DIRECT = "direct"
    RANSAC = "ransac"


@dataclass(frozen=True)
class RansacOptions:
    """RANSAC settings of the ``ransac`` path (paper: 10,000 hypotheses, 0.01 m, within 80 m)."""

    iterations: int = RANSAC_ITERATIONS
    threshold: float = RANSAC_THRESHOLD
    max_depth: float = RANSAC_MAX_DEPTH
    seed: int = 0


@dataclass(frozen=True)
class PredictTimings:
    """Wall time of each stage (ms)."""

    preprocess_ms: float
    forward_ms: float
    postprocess_ms: float


@dataclass(frozen=True)
class Prediction:
    """Road geometry of one image at the output size ``(H, W)`` (numpy).

    Attributes:
        gamma: ``(H, W)`` float32, height above the road over depth (dimensionless); NaN
            only on the ransac path where the predicted depth is unusable.
        depth: ``(H, W)`` float32 z-depth (m); NaN where not ``valid``.
        height: ``(H, W)`` float32 height above the road ``gamma * depth`` (m); NaN where not ``valid``.
        valid: ``(H, W)`` bool.
        normal: ``(3,)`` float64 unit road normal (camera frame, up): predicted (direct) or fitted (ransac).
        camera: the given camera seen at these maps' size: the intrinsics actually used
            (``camera.K`` at ``(W, H)``) and the given camera height.
        gamma_path: the path taken.
        model_size: ``(width, height)`` the network ran at.
        plane: the RANSAC fit on the ransac path, else None.
        timings: per-stage wall time.
    """

    gamma: np.ndarray
    depth: np.ndarray
    height: np.ndarray
    valid: np.ndarray
    normal: np.ndarray
    camera: PinholeCamera
    gamma_path: GammaPath
    model_size: tuple[int, int]
    timings: PredictTimings
    plane: PlaneFit | None = None

    @property
    def camera_height(self) -> float:
        """The camera height (m) behind ``depth``: the given one, or the fitted plane's (ransac)."""
        return self.camera.camera_height if self.plane is None else float(self.plane.camera_height)


def for_inference(model: GfM | DepthNet) -> GfM | DepthNet:
    """Put a network in its serving form, in place: eval mode, channels-last weights (faster
    convolutions on CPU). Everything that serves maps (``gfm predict``, ``gfm eval``, the
    service's model cache) prepares its model with this one function, so that their outputs
    agree bit for bit; a model not prepared gives maps that differ in the last float bits."""
    return model.eval().to(memory_format=torch.channels_last)


def _resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(B, C, h, w)`` -> ``(B, C, H, W)`` bilinear; ``size`` is ``(W, H)``."""
    if tuple(x.shape[-2:]) == (size[1], size[0]):
        return x
    return F.interpolate(x, size=(size[1], size[0]), mode="bilinear", align_corners=False)


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().float().cpu().numpy()[0, 0]


def _device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


def _model_size(model: torch.nn.Module, input_size: tuple[int, int] | None) -> tuple[int, int]:
    if input_size is not None:
        return int(input_size[0]), int(input_size[1])
    config = getattr(model, "config", None)
    if config is None:
        raise GeometryInputError(f"model: {type(model).__name__} has no config to take its input size from")
    return int(config.width), int(config.height)


def predict(
    model: GfM | DepthNet,
    image: np.ndarray,
    camera: PinholeCamera,
    *,
    input_size: tuple[int, int] | None = None,
    output_size: tuple[int, int] | None = None,
    gamma_path: GammaPath | None = None,
    ransac: RansacOptions = RansacOptions(),
    up: np.ndarray | Sequence[float] = UP,
) -> Prediction:
    """Predict the road geometry of one image.

    Args:
        model: a :class:`~models.gfm.GfM` or a depth-only :class:`~models.depth_net.DepthNet`;
            it runs in eval mode (its mode is restored afterwards) on its own device.
        image: ``(H0, W0, 3)`` uint8 RGB.
        camera: the camera of ``image``: intrinsics stated for ``W0 x H0``, camera height (m).
        input_size: ``(width, height)`` the network runs at, multiples of 32; default the
            model's nominal size (``model.config``).
        output_size: ``(width, height)`` of the maps; default ``input_size``. Pass
            ``camera.size`` for maps at the image's own resolution.
        gamma_path: default ``direct`` for a GfM, ``ransac`` for a DepthNet (its only path).
        ransac: RANSAC settings of the ransac path.
        up: reference "up" the fitted plane's normal is oriented to (ransac path).

    Return:
        :class:`Prediction` at ``output_size``.

    Raises:
        GeometryInputError: wrong image shape or dtype, an image that is not of the camera's
            size, an unsupported model or path.
    """
    check_rgb(image)
    if image.shape[1] != camera.width or image.shape[0] != camera.height:
        raise GeometryInputError(f"image: {image.shape[1]}x{image.shape[0]}, but the camera is stated for "
                                 f"{camera.width}x{camera.height}")
    if isinstance(model, GfM):
        path = gamma_path or GammaPath.DIRECT
    elif isinstance(model, DepthNet):
        path = gamma_path or GammaPath.RANSAC
        if path is not GammaPath.RANSAC:
            raise GeometryInputError("gamma_path: a depth-only model has no gamma output; use GammaPath.RANSAC")
    else:
        raise GeometryInputError(f"model: expected GfM or DepthNet, got {type(model).__name__}")
    model_size = _model_size(model, input_size)
    out_size = model_size if output_size is None else (int(output_size[0]), int(output_size[1]))
    out_camera = camera.resized(*out_size)

    t0 = time.perf_counter()
    x = image_tensor(resize_rgb(image, *model_size)).to(_device(model)).contiguous(memory_format=torch.channels_last)
    t1 = time.perf_counter()
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            out = model(x, num_scales=1)
            if isinstance(model, GfM):
                gamma = _resize(out.gamma[0].float(), out_size)
                normal = out.normal.float()
                t2 = time.perf_counter()
                depth_res = depth_from_gamma(gamma, out_camera.K_tensor().to(gamma.device), normal,
                                             torch.tensor([out_camera.camera_height], device=gamma.device))
                valid = _np(depth_res.valid).astype(bool)
                gamma_np = _np(gamma)
                depth_np = _np(depth_res.depth)
            else:
                depth_np = _np(1.0 / _resize(1.0 / out.depth[0].float(), out_size))  # resize inverse depth
                t2 = time.perf_counter()
    finally:
        model.train(was_training)

    if path is GammaPath.DIRECT:
        depth = np.where(valid, depth_np, np.nan).astype(np.float32)
        return Prediction(
            gamma=gamma_np.astype(np.float32), depth=depth, height=(gamma_np * depth).astype(np.float32), valid=valid,
            normal=normal[0].cpu().numpy().astype(np.float64), camera=out_camera, gamma_path=path,
            model_size=model_size, timings=_timings(t0, t1, t2),
        )
    if isinstance(model, GfM):
        depth_np = np.where(valid, depth_np, np.nan)  # the GfM's own depth, unusable where not valid
    fit = gamma_from_depth_ransac(depth_np.astype(np.float64), out_camera.K, max_depth=ransac.max_depth,
                                  iterations=ransac.iterations, threshold=ransac.threshold, seed=ransac.seed, up=up)
    gamma = fit.gamma.astype(np.float32)
    depth = np.where(fit.valid, depth_np, np.nan).astype(np.float32)
    return Prediction(
        gamma=gamma, depth=depth, height=(gamma * depth).astype(np.float32), valid=fit.valid,
        normal=np.asarray(fit.plane.normal, dtype=np.float64), camera=out_camera, gamma_path=path,
        model_size=model_size, timings=_timings(t0, t1, t2), plane=fit.plane,
    )


def _timings(t0: float, t1: float, t2: float) -> PredictTimings:
    ms = lambda a, b: round((b - a) * 1000.0, 3)  # noqa: E731
    return PredictTimings(preprocess_ms=ms(t0, t1), forward_ms=ms(t1, t2), postprocess_ms=ms(t2, time.perf_counter()))
