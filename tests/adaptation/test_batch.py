"""adaptation/batch.py: TripletBatch's accessors and its validation of every field."""

from __future__ import annotations

import pytest
import torch

from adaptation.batch import TripletBatch
from models.checks import GeometryInputError

B, H, W = 2, 32, 64  # make_triplet_batch's defaults
FIELDS = ("frames", "K", "camera_height", "normal_ref", "poses")


def test_triplet_batch_accessors_and_to(make_triplet_batch) -> None:
    batch = make_triplet_batch()
    assert batch.frames.shape == (B, 3, 3, H, W)
    assert batch.target.shape == (B, 3, H, W) and len(batch.sources) == 2
    torch.testing.assert_close(batch.target, batch.frames[:, 1])
    torch.testing.assert_close(batch.sources[0], batch.frames[:, 0])
    torch.testing.assert_close(batch.sources[1], batch.frames[:, 2])
    R, t = batch.source_pose(1)
    assert R.shape == (B, 3, 3) and t.tolist() == [[0.0, 0.0, -0.5]] * B
    assert batch.source_pose(0)[1].tolist() == [[0.0, 0.0, 0.5]] * B
    moved = batch.to("cpu")
    assert isinstance(moved, TripletBatch) and torch.equal(moved.frames, batch.frames)
    assert torch.equal(moved.poses, batch.poses)
    with pytest.raises(GeometryInputError, match="no poses"):
        make_triplet_batch(with_poses=False).source_pose(0)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("frames", torch.rand(B, 3, H, W), "frames: expected shape (B, 3, 3, H, W)"),
        ("frames", torch.zeros(B, 3, 3, H, W, dtype=torch.uint8), "frames: expected a floating-point"),
        ("frames", torch.full((B, 3, 3, H, W), 2.0), "frames: values must lie in [0, 1]"),
        ("frames", torch.full((B, 3, 3, H, W), -0.1), "frames: values must lie in [0, 1]"),
        ("K", torch.eye(3).expand(B, 3, 3) * torch.tensor([0.0, 1.0, 1.0]).view(1, 3, 1), "fx"),
        ("K", torch.eye(3).expand(B + 1, 3, 3).clone(), "batch sizes differ"),
        ("camera_height", torch.tensor([1.5, -1.0]), "camera_height: must be > 0"),
        ("camera_height", torch.tensor([[1.5], [1.5]]), "camera_height: expected shape (B)"),
        ("normal_ref", torch.tensor([[0.0, -0.5, 0.0]] * B), "normal_ref: must be unit length"),
        ("poses", torch.zeros(B, 2, 4, 4), "poses: must be finite rigid transforms"),
        ("poses", torch.eye(4).repeat(B, 2, 1, 1) * torch.tensor(float("nan")), "poses: must be finite"),
        ("poses", torch.eye(4).repeat(B, 3, 1, 1), "poses: expected shape (B, 2, 4, 4)"),
        ("poses", torch.eye(4).repeat(B + 1, 2, 1, 1), "batch sizes differ"),
    ],
)
def test_triplet_batch_rejects_bad_fields(make_triplet_batch, field: str, value: torch.Tensor, message: str) -> None:
    good = make_triplet_batch()
    kwargs = {name: getattr(good, name) for name in FIELDS}
    kwargs[field] = value
    with pytest.raises(GeometryInputError) as info:
        TripletBatch(**kwargs)
    assert message in str(info.value)
