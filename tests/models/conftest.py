"""Fixtures shared by the network tests of ``tests/models``."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import pytest
import torch

"""Not collected as a doctest module: with several test directories on the command line
(``pytest tests/models tests/adaptation``) pytest would import a second module named
``conftest`` and stop at "import file mismatch"."""

PyramidCheck = Callable[[Sequence[torch.Tensor], int, int, int], None]


def _check_pyramid(maps: Sequence[torch.Tensor], batch: int, height: int, width: int) -> None:
    assert len(maps) == 4
    for s, m in enumerate(maps):
        assert m.shape == (batch, 1, height // 2**s, width // 2**s)


@pytest.fixture
def check_pyramid() -> PyramidCheck:
    """Assert that ``maps`` are the 4-scale pyramid ``(batch, 1, H / 2^s, W / 2^s)``, finest first."""
    return _check_pyramid
