"""Fixtures shared by the tests of ``tests/adaptation``: small road scenes rendered exactly
(intrinsics, band-limited textures, a textured road plane seen from two poses), a
batch of frame triplets, and rendered synthetic clips as the triplet source's input."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from adaptation.batch import TripletBatch
from adaptation.synthetic.domains import render_clip
from adaptation.triplets import ClipFrames
from models import geometry as G
from models.geometry import normal_from_pitch_roll

"""Not collected as a doctest module: with several test directories on the command line
(``pytest tests/models tests/adaptation``) pytest would import a second module named
``conftest`` and stop at "import file mismatch"."""

H, W = 32, 48
"""Size of the scenes' images."""


class RoadScenes:
    """Helpers that build the scenes; one instance is the ``scenes`` fixture."""

    height, width = H, W

    @staticmethod
    def intrinsics(batch: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(batch, 3, 3)`` intrinsics of a ``W x H`` image, principal point off-centre."""
        K = torch.tensor([[42.0, 0.0, 23.2], [0.0, 38.0, 14.6], [0.0, 0.0, 1.0]], dtype=dtype)
        return K.expand(batch, 3, 3).clone()

    @staticmethod
    def smooth_texture(batch: int, height: int = H, width: int = W, seed: int = 0,
                       dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Random texture, band-limited so bilinear resampling is accurate."""
        gen = torch.Generator().manual_seed(seed)
        coarse = torch.rand(batch, 3, height // 4, width // 4, generator=gen, dtype=dtype)
        return F.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=True).clamp(0, 1)

    @classmethod
    def plane_setup(cls, batch: int = 2, dtype: torch.dtype = torch.float64):
        """``K, R, t, normal, camera_height`` of cameras pitched down far enough that every
        pixel sees the road (horizon above the image), with a small target->source motion."""
        K = cls.intrinsics(batch, dtype)
        normal = G.normal_from_pitch_roll(torch.tensor([28.0, 32.0])[:batch], torch.tensor([1.0, -2.0])[:batch])
        normal = normal.to(dtype)
        height = torch.tensor([1.5, 1.2], dtype=dtype)[:batch]
        R, t = G.pose_vec_to_matrix(torch.tensor([[0.0, 0.02, 0.0], [0.01, -0.01, 0.0]], dtype=dtype)[:batch],
                                    torch.tensor([[0.05, 0.0, -0.6], [-0.05, 0.02, 0.5]], dtype=dtype)[:batch])
        return K, R, t, normal, height

    @staticmethod
    def plane_texture(pixels: torch.Tensor) -> torch.Tensor:
        """A smooth RGB texture evaluated at continuous pixel coordinates ``(B, 2, H, W)``."""
        u, v = pixels[:, 0:1], pixels[:, 1:2]
        channels = [0.5 + 0.2 * torch.sin(0.21 * u + 0.13 * v + c) + 0.2 * torch.cos(0.07 * u - 0.29 * v + 2 * c)
                    for c in (0.0, 1.0, 2.0)]
        return torch.cat(channels, dim=1)


@pytest.fixture
def scenes() -> RoadScenes:
    """The :class:`RoadScenes` helpers."""
    return RoadScenes()


def _triplet_batch(with_poses: bool = True, batch: int = 2, height: int = 32, width: int = 64) -> TripletBatch:
    gen = torch.Generator().manual_seed(0)
    coarse = torch.rand(batch * 3, 3, height // 4, width // 4, generator=gen)
    frames = F.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
    K = torch.tensor([[40.0, 0.0, 31.5], [0.0, 45.0, 15.5], [0.0, 0.0, 1.0]]).expand(batch, 3, 3)
    poses = torch.eye(4).repeat(batch, 2, 1, 1)
    poses[:, 0, 2, 3] = 0.5   # t-1: the previous camera is behind, P_s = P_t + [0, 0, 0.5]
    poses[:, 1, 2, 3] = -0.5  # t+1: the next camera is ahead
    return TripletBatch(frames=frames.view(batch, 3, 3, height, width), K=K.clone(),
                        camera_height=torch.full((batch,), 1.5), normal_ref=normal_from_pitch_roll(torch.zeros(batch)),
                        poses=poses if with_poses else None)


@pytest.fixture
def make_triplet_batch() -> Callable[..., TripletBatch]:
    """``make_triplet_batch(with_poses=True, batch=2, height=32, width=64)``: smooth random
    frames, a forward-driving camera 1.5 m above a level road, 0.5 m per frame."""
    return _triplet_batch


def _clip_frames(domain: str, frames: int, seed: int, width: int, height: int) -> ClipFrames:
    rendered = render_clip(domain, frames, seed=seed, width=width, height=height)
    first = rendered[0]
    return ClipFrames(frames=[f.image for f in rendered], K=first.K, camera_height=float(first.camera_height),
                      normal_ref=np.asarray(first.normal, dtype=np.float64),
                      poses=np.stack([f.pose for f in rendered]), name=domain)


@pytest.fixture(scope="session")
def clip_frames() -> Callable[..., ClipFrames]:
    """``clip_frames(domain, frames, seed, width, height)``: a rendered synthetic clip with its
    metric poses and mounting normal, as :class:`adaptation.triplets.ClipFrames`."""
    return _clip_frames
