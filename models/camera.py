"""The camera a frame comes from: pinhole intrinsics at a stated size, height, mounting.

One form of a camera for the whole library, the CLI and the service: a
:class:`PinholeCamera` holds ``K`` as a ``(3, 3)`` float64 numpy array in pixels of an image
of ``width`` x ``height``, and the camera height above the road in metres. The service's
pydantic schema converts to it once at the edge (:meth:`PinholeCamera.from_matrix`).

Convention (METHOD.md, OpenCV): x right, y down, z forward; pixel centres at integer
coordinates, ``u`` along the width. Resizing an image maps ``u' = (u + 0.5) * s - 0.5``,
the mapping ``cv2.resize`` uses, so ``fx' = fx * sx`` and ``cx' = (cx + 0.5) * sx - 0.5``.
The mounting normal is the road normal in the camera frame pointing up, away from the road;
a level camera has ``[0, -1, 0]``.

Example:
    >>> cam = PinholeCamera.from_matrix([[100.0, 0, 63.5], [0, 100.0, 31.5], [0, 0, 1]], 128, 64, 1.5)
    >>> cam.resized(64, 32).K[0]
    array([50. ,  0. , 31.5])
    >>> mounting_normal(0.0, 0.0)
    array([-0., -1., -0.])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from models.checks import GeometryInputError
from models.geometry import LEVEL_NORMAL, normal_from_pitch_roll

__all__ = ["LEVEL_NORMAL", "PinholeCamera", "mounting_normal", "scale_intrinsics"]  # LEVEL_NORMAL: models.geometry's


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image resized from ``from_size`` to ``to_size`` (both (width, height)).

    Args:
        K: ``(..., 3, 3)`` intrinsics (px).
        from_size, to_size: (width, height), pixels, > 0.

    Return:
        ``(..., 3, 3)`` float64 intrinsics (pixel-centre convention of the module docstring).

    Example:
        >>> scale_intrinsics(np.eye(3), (4, 2), (2, 1))[0]
        array([ 0.5 ,  0.  , -0.25])
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape[-2:] != (3, 3):
        raise GeometryInputError(f"K: expected shape (..., 3, 3), got {K.shape}")
    (w0, h0), (w1, h1) = from_size, to_size
    if min(w0, h0, w1, h1) <= 0:
        raise GeometryInputError(f"image sizes must be positive, got {from_size} -> {to_size}")
    sx, sy = w1 / w0, h1 / h0
    out = K.copy()
    out[..., 0, 0] *= sx
    out[..., 0, 1] *= sx
    out[..., 1, 1] *= sy
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def mounting_normal(pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """``(3,)`` float64 up road normal of a camera mounted at ``pitch_deg`` / ``roll_deg``.

    ``pitch_deg > 0`` tilts the optical axis down towards the road, ``roll_deg > 0`` tips
    image-right down; ``n = [-sin(r) cos(p), -cos(r) cos(p), -sin(p)]``
    (:func:`models.geometry.normal_from_pitch_roll`, computed in float64 so that the CLI,
    the service and the adaptation loop get the same bits).
    """
    n = normal_from_pitch_roll(float(pitch_deg), float(roll_deg), dtype=torch.float64)
    return n[0].numpy()


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera at one image size.

    Attributes:
        K: ``(3, 3)`` float64 intrinsics in pixels of a ``width`` x ``height`` image;
            ``fx, fy > 0``, finite, last row ``[0, 0, 1]``.
        width, height: the image size the intrinsics are stated for (px, > 0).
        camera_height: height of the camera centre above the road plane (m, > 0).
    """

    K: np.ndarray
    width: int
    height: int
    camera_height: float

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise GeometryInputError(f"K: expected a finite (3, 3) matrix, got shape {K.shape}")
        if not (K[0, 0] > 0 and K[1, 1] > 0) or not np.allclose(K[2], (0.0, 0.0, 1.0)):
            raise GeometryInputError(f"K: need fx, fy > 0 and last row [0, 0, 1], got {K.tolist()}")
        if not (int(self.width) > 0 and int(self.height) > 0):
            raise GeometryInputError(f"width, height: must be > 0, got {self.width}x{self.height}")
        if not (np.isfinite(self.camera_height) and self.camera_height > 0):
            raise GeometryInputError(f"camera_height: must be finite and > 0 m, got {self.camera_height}")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "camera_height", float(self.camera_height))

    @classmethod
    def from_matrix(cls, K: np.ndarray | Sequence[Sequence[float]], width: int, height: int,
                    camera_height: float) -> PinholeCamera:
        """A camera from a ``(3, 3)`` matrix (any nested sequence) stated for ``width`` x ``height``."""
        return cls(K=np.asarray(K, dtype=np.float64), width=width, height=height, camera_height=camera_height)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    def resized(self, width: int, height: int) -> PinholeCamera:
        """The same camera seen through an image resampled to ``width`` x ``height``."""
        if (width, height) == self.size:
            return self
        return PinholeCamera(scale_intrinsics(self.K, self.size, (width, height)), width, height, self.camera_height)

    def K_tensor(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(1, 3, 3)`` intrinsics for the batched geometry of :mod:`models.geometry`."""
        return torch.from_numpy(self.K.copy()).to(dtype)[None]
