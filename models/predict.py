"""The one prediction pipeline: image + camera -> gamma, depth, height, valid, normal.

``gfm predict``, ``gfm eval``, the service's ``POST /v1/infer``, stream inference, the
adaptation gate and the benchmarks all call :func:`predict`; nothing else runs a network
forward for outputs that leave the library.

Steps: resize the RGB image to the model's input size (:func:`models.images.resize_rgb`,
intrinsics scaled with it), one forward pass of the whole batch (finest scale only; a GfM's
forward comes from a :class:`~models.runtime.GfmRuntime`: torch, channels-last, or the same
network on ONNX Runtime, :mod:`models.onnx_runtime`), then per image at its output size either

- ``direct`` (GfM): the gamma map, resized bilinearly if the output size differs, and depth
  in closed form ``d = h_c / (gamma - n . r)`` (:func:`models.geometry.depth_from_gamma`)
  with the predicted normal, the given camera height and the intrinsics at the output size;
- ``ransac`` (depth-only baselines, or a GfM's own depth as an ablation): the predicted
  depth, resized on inverse depth, and gamma from the RANSAC road plane of
  :mod:`models.ransac` (normal and camera height are then the fitted ones).

Invalid pixels, one rule: ``valid`` is False where the closed form has no finite positive
depth within ``models.geometry.DEFAULT_MAX_DEPTH`` (sky, horizon, behind the camera), where the
baseline's depth is unusable, or on the camera's static mask (its bonnet, a logo:
:class:`models.static_mask.StaticMask`, rasterised at the output size; the ransac path fits no
plane there either); there ``depth`` and ``height`` are **NaN**, and ``gamma`` stays the
network's value on the direct path (NaN on the ransac path, whose gamma comes from the depth).
So ``height == gamma * depth`` holds bit for bit wherever ``valid`` and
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

import dataclasses
import enum
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models import config as model_config
from models.depth_net import DepthNet
from models.geometry import LEVEL_NORMAL, depth_from_gamma
from models.gfm import GfM
from models.images import check_rgb, image_tensor, resize_rgb
from models.ransac import RANSAC_ITERATIONS, RANSAC_MAX_DEPTH, RANSAC_THRESHOLD, PlaneFit, gamma_from_depth_ransac
from models.runtime import GfmRuntime, TorchRuntime, eval_forward
from models.static_mask import StaticMask

__all__ = ["GammaPath", "Prediction", "PredictTimings", "RansacOptions", "for_inference", "predict", "predict_batch"]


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
        scene: ``(H, W)`` bool, the pixels off the camera's static mask (not ``valid`` on it;
            the pictures grey gamma there too), None when no mask was given.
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
    scene: np.ndarray | None = None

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
    """``(1, 1, H, W)`` tensor -> ``(H, W)`` float32 numpy."""
    return x.detach().float().cpu().numpy()[0, 0]


def _model_size(model: GfM | DepthNet | GfmRuntime, input_size: tuple[int, int] | None) -> tuple[int, int]:
    fixed = getattr(model, "fixed_size", None)
    if input_size is not None:
        size = int(input_size[0]), int(input_size[1])
        if fixed is not None and size != tuple(fixed):
            raise GeometryInputError(f"input_size: this {model.name} runtime runs at {fixed[0]}x{fixed[1]}, "
                                     f"got {size[0]}x{size[1]}")
        return size
    if fixed is not None:
        return int(fixed[0]), int(fixed[1])
    config = getattr(model, "config", None)
    if config is None:
        raise GeometryInputError(f"model: {type(model).__name__} has no config to take its input size from")
    return model_config.input_size(config)


def _gamma_path(model: GfM | DepthNet | GfmRuntime, gamma_path: GammaPath | None) -> GammaPath:
    if isinstance(model, (GfM, GfmRuntime)):
        return gamma_path or GammaPath.DIRECT
    if isinstance(model, DepthNet):
        if (gamma_path or GammaPath.RANSAC) is not GammaPath.RANSAC:
            raise GeometryInputError("gamma_path: a depth-only model has no gamma output; use GammaPath.RANSAC")
        return GammaPath.RANSAC
    raise GeometryInputError(f"model: expected GfM, a GfmRuntime or DepthNet, got {type(model).__name__}")


def predict(
    model: GfM | DepthNet | GfmRuntime,
    image: np.ndarray,
    camera: PinholeCamera,
    *,
    input_size: tuple[int, int] | None = None,
    output_size: tuple[int, int] | None = None,
    gamma_path: GammaPath | None = None,
    ransac: RansacOptions = RansacOptions(),
    up: np.ndarray | Sequence[float] = LEVEL_NORMAL,
    static_mask: StaticMask | None = None,
) -> Prediction:
    """Predict the road geometry of one image.

    Args:
        model: a :class:`~models.gfm.GfM` (run by :class:`~models.runtime.TorchRuntime`: eval
            mode for the call, its mode restored afterwards, on its own device), a
            :class:`~models.runtime.GfmRuntime` (e.g. :class:`models.onnx_runtime.OnnxRuntime`)
            or a depth-only :class:`~models.depth_net.DepthNet`.
        image: ``(H0, W0, 3)`` uint8 RGB.
        camera: the camera of ``image``: intrinsics stated for ``W0 x H0``, camera height (m).
        input_size: ``(width, height)`` the network runs at, multiples of 32; default the
            runtime's fixed size or the model's nominal size (``model.config``).
        output_size: ``(width, height)`` of the maps; default ``input_size``. Pass
            ``camera.size`` for maps at the image's own resolution.
        gamma_path: default ``direct`` for a GfM, ``ransac`` for a DepthNet (its only path).
        ransac: RANSAC settings of the ransac path.
        up: reference "up" the fitted plane's normal is oriented to (ransac path).
        static_mask: where the camera sees no scene; those pixels are not ``valid`` (None: none).

    Return:
        :class:`Prediction` at ``output_size``.

    Raises:
        GeometryInputError: wrong image shape or dtype, an image that is not of the camera's
            size, an unsupported model or path, an input size the runtime does not run at.
    """
    return predict_batch(model, [image], [camera], input_size=input_size, output_sizes=[output_size],
                         gamma_path=gamma_path, ransac=ransac, up=up, static_masks=[static_mask])[0]


def predict_batch(
    model: GfM | DepthNet | GfmRuntime,
    images: Sequence[np.ndarray],
    cameras: Sequence[PinholeCamera],
    *,
    input_size: tuple[int, int] | None = None,
    output_sizes: Sequence[tuple[int, int] | None] | None = None,
    gamma_path: GammaPath | None = None,
    ransac: RansacOptions = RansacOptions(),
    up: np.ndarray | Sequence[float] = LEVEL_NORMAL,
    static_masks: Sequence[StaticMask | None] | None = None,
) -> list[Prediction]:
    """:func:`predict` for several images in one network forward (the service's micro-batches).

    Each image keeps its own camera and output size; prediction ``i`` equals
    ``predict(model, images[i], cameras[i], output_size=output_sizes[i], ...)`` up to the
    float rounding of a batched forward. ``timings.preprocess_ms`` and ``forward_ms`` are the
    whole batch's (shared by its predictions), ``postprocess_ms`` each image's own.

    Args:
        images: ``N >= 1`` images ``(H0_i, W0_i, 3)`` uint8 RGB.
        cameras: their ``N`` cameras.
        output_sizes: ``N`` output sizes (None entries: the input size), or None for all.
        static_masks: ``N`` static masks (None entries: none), or None for none at all.
        model, input_size, gamma_path, ransac, up: as for :func:`predict`.

    Raises:
        GeometryInputError: as :func:`predict`, or lists of different lengths or empty.
    """
    outs = [None] * len(images) if output_sizes is None else list(output_sizes)
    masks = [None] * len(images) if static_masks is None else list(static_masks)
    if not images or not len(images) == len(cameras) == len(outs) == len(masks):
        raise GeometryInputError(f"images: need N >= 1 images with as many cameras, output sizes and static masks, "
                                 f"got {len(images)}, {len(cameras)}, {len(outs)}, {len(masks)}")
    for image, camera in zip(images, cameras):
        check_rgb(image)
        if image.shape[1] != camera.width or image.shape[0] != camera.height:
            raise GeometryInputError(f"image: {image.shape[1]}x{image.shape[0]}, but the camera is stated for "
                                     f"{camera.width}x{camera.height}")
    path = _gamma_path(model, gamma_path)
    model_size = _model_size(model, input_size)

    t0 = time.perf_counter()
    x = torch.cat([image_tensor(resize_rgb(image, *model_size)) for image in images])
    t1 = time.perf_counter()
    if isinstance(model, DepthNet):
        depth_b, gamma_b, normal_b = eval_forward(model, x).depth[0].float().cpu(), None, None
    else:
        gamma_b, normal_b = (TorchRuntime(model) if isinstance(model, GfM) else model).forward(x)
    t2 = time.perf_counter()
    predictions = []
    for i, camera in enumerate(cameras):
        t3 = time.perf_counter()
        out_size = model_size if outs[i] is None else (int(outs[i][0]), int(outs[i][1]))
        out_camera = camera.resized(*out_size)
        scene = None if masks[i] is None else ~masks[i].mask(out_size[1], out_size[0])
        with torch.inference_mode():
            if gamma_b is None:
                depth = _np(1.0 / _resize(1.0 / depth_b[i:i + 1], out_size))  # depth resized as inverse depth
                pred = _from_depth(depth, out_camera, path, model_size, ransac, up, scene)
            else:
                gamma = _resize(gamma_b[i:i + 1], out_size)
                normal = normal_b[i:i + 1]
                depth_res = depth_from_gamma(gamma, out_camera.K_tensor().to(gamma.device), normal,
                                             torch.tensor([out_camera.camera_height], device=gamma.device))
                valid = _np(depth_res.valid).astype(bool)
                pred = _from_gamma(_np(gamma), _np(depth_res.depth), valid if scene is None else valid & scene,
                                   normal[0].cpu().numpy().astype(np.float64), out_camera, path, model_size,
                                   ransac, up, scene)
        predictions.append(dataclasses.replace(pred, scene=scene, timings=_timings(t0, t1, t2, t3)))
    return predictions


def _from_gamma(gamma: np.ndarray, depth: np.ndarray, valid: np.ndarray, normal: np.ndarray, camera: PinholeCamera,
                path: GammaPath, model_size: tuple[int, int], ransac: RansacOptions,
                up: np.ndarray | Sequence[float], scene: np.ndarray | None) -> Prediction:
    """A GfM's maps at the output size: the direct path, or its own depth through RANSAC."""
    depth = np.where(valid, depth, np.nan)  # unusable where not valid
    if path is GammaPath.RANSAC:
        return _from_depth(depth, camera, path, model_size, ransac, up, scene)
    depth = depth.astype(np.float32)
    return Prediction(
        gamma=gamma.astype(np.float32), depth=depth, height=(gamma * depth).astype(np.float32), valid=valid,
        normal=normal, camera=camera, gamma_path=path, model_size=model_size, timings=_NO_TIMINGS,
    )


def _from_depth(depth: np.ndarray, camera: PinholeCamera, path: GammaPath, model_size: tuple[int, int],
                ransac: RansacOptions, up: np.ndarray | Sequence[float], scene: np.ndarray | None) -> Prediction:
    """The ransac path: gamma from the RANSAC road plane of a depth map at the output size, with no
    depth (so no plane sample) off ``scene``."""
    if scene is not None:
        depth = np.where(scene, depth, np.nan)
    try:
        fit = gamma_from_depth_ransac(depth.astype(np.float64), camera.K, max_depth=ransac.max_depth,
                                      iterations=ransac.iterations, threshold=ransac.threshold, seed=ransac.seed, up=up)
    except GeometryInputError as e:  # too little road for the plane: say what the mask took
        if scene is None:
            raise
        raise GeometryInputError(f"{e}; the camera's static mask leaves {1 - scene.mean():.0%} of the image "
                                 "out of the road-plane fit") from None
    gamma = fit.gamma.astype(np.float32)
    depth = np.where(fit.valid, depth, np.nan).astype(np.float32)
    return Prediction(
        gamma=gamma, depth=depth, height=(gamma * depth).astype(np.float32), valid=fit.valid,
        normal=np.asarray(fit.plane.normal, dtype=np.float64), camera=camera, gamma_path=path,
        model_size=model_size, timings=_NO_TIMINGS, plane=fit.plane,
    )


_NO_TIMINGS = PredictTimings(0.0, 0.0, 0.0)


def _timings(t0: float, t1: float, t2: float, t3: float) -> PredictTimings:
    """Batch preprocess ``t0 -> t1``, batch forward ``t1 -> t2``, this item's postprocess ``t3 -> now``."""
    ms = lambda a, b: round((b - a) * 1000.0, 3)  # noqa: E731
    return PredictTimings(preprocess_ms=ms(t0, t1), forward_ms=ms(t1, t2), postprocess_ms=ms(t3, time.perf_counter()))
