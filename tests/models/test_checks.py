"""models/checks.py: every guard names its argument."""

from __future__ import annotations

import pytest
import torch

from models import checks
from models.checks import (
    GeometryInputError,
    check_float,
    check_intrinsics,
    check_positive,
    check_same_batch,
    check_same_dtype,
    check_shape,
    check_unit_normal,
)

K = torch.tensor([[[50.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]]])


def test_check_shape_accepts_symbols_and_exact_sizes() -> None:
    check_shape(torch.zeros(2, 3, 4, 5), ["B", "3", "H", "W"], "image")
    with pytest.raises(GeometryInputError, match=r"^image: expected shape \(B, 3, H, W\), got \(2, 4, 4, 5\)$"):
        check_shape(torch.zeros(2, 4, 4, 5), ["B", "3", "H", "W"], "image")
    with pytest.raises(GeometryInputError, match=r"depth: expected shape \(B, 1, H, W\), got \(1, 1, 4\)"):
        check_shape(torch.zeros(1, 1, 4), ["B", "1", "H", "W"], "depth")
    with pytest.raises(GeometryInputError, match=r"got \(0, 3\)"):  # a symbolic size must be > 0
        check_shape(torch.zeros(0, 3), ["B", "3"], "normal")
    with pytest.raises(GeometryInputError, match="mask: expected a torch.Tensor, got ndarray"):
        import numpy as np

        check_shape(np.zeros((2, 3)), ["B", "3"], "mask")  # type: ignore[arg-type]


def test_check_float_and_positive() -> None:
    check_float(torch.zeros(2, dtype=torch.float16), "x")
    with pytest.raises(GeometryInputError, match="height: expected a floating-point dtype, got torch.int64"):
        check_float(torch.ones(2, dtype=torch.int64), "height")
    check_positive(torch.tensor([0.1, 3.0]), "height")
    check_positive(torch.zeros(0), "height")  # empty: nothing to refuse
    with pytest.raises(GeometryInputError, match=r"height: must be > 0, got min -1"):
        check_positive(torch.tensor([1.0, -1.0]), "height")
    with pytest.raises(GeometryInputError, match="height: must be > 0"):
        check_positive(torch.tensor([0.0]), "height")
    with pytest.raises(GeometryInputError, match="height: contains inf or NaN"):
        check_positive(torch.tensor([float("nan")]), "height")


@pytest.mark.parametrize(("bad", "message"), [
    (K[0], r"K_src: expected shape \(B, 3, 3\)"),
    (K.long(), "K_src: expected a floating-point"),
    (K * torch.tensor([[[-1.0], [1.0], [1.0]]]), r"K_src: focal length fx"),
    (K * torch.tensor([[[1.0], [0.0], [1.0]]]), r"K_src: focal length fy"),
    (K + torch.tensor([[[0.0] * 3, [0.0] * 3, [0.0, 0.5, 0.0]]]), "K_src: bottom row must be"),
    (K + torch.tensor([[[0.0, 0.0, float("inf")], [0.0] * 3, [0.0] * 3]]), "K_src: contains inf or NaN"),
])
def test_check_intrinsics_names_the_argument(bad: torch.Tensor, message: str) -> None:
    check_intrinsics(K, "K_src")
    with pytest.raises(GeometryInputError, match=message):
        check_intrinsics(bad, "K_src")


def test_check_unit_normal_tolerance() -> None:
    check_unit_normal(torch.tensor([[0.0, -1.0, 0.0], [0.6, 0.0, 0.8]]))
    check_unit_normal(torch.tensor([[0.0, -1.0 - 0.5 * checks.UNIT_NORMAL_TOL, 0.0]]))
    with pytest.raises(GeometryInputError, match="normal_ref: must be unit length"):
        check_unit_normal(torch.tensor([[0.0, -1.0 - 2 * checks.UNIT_NORMAL_TOL, 0.0]]), "normal_ref")
    with pytest.raises(GeometryInputError, match=r"normal: expected shape \(B, 3\)"):
        check_unit_normal(torch.tensor([0.0, -1.0, 0.0]))


def test_batch_and_dtype_agreement_list_every_argument() -> None:
    check_same_batch()
    check_same_batch(("a", torch.zeros(2, 3)), ("b", torch.zeros(2)))
    with pytest.raises(GeometryInputError, match="batch sizes differ: gamma=2, K=3"):
        check_same_batch(("gamma", torch.zeros(2, 1, 4, 4)), ("K", torch.zeros(3, 3, 3)))
    check_same_dtype(("a", torch.zeros(1)), ("b", torch.zeros(2)))
    with pytest.raises(GeometryInputError, match="dtypes differ: a=torch.float32, b=torch.float16"):
        check_same_dtype(("a", torch.zeros(1)), ("b", torch.zeros(1, dtype=torch.float16)))
