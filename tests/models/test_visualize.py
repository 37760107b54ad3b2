"""Pictures: colour maps with fixed ranges, loss curves with fractions kept off the loss axis."""

from __future__ import annotations

import numpy as np
import pytest

from models.checks import GeometryInputError
from models.visualize import GAMMA_STYLE, INVALID_BGR, colourise, loss_figure, plot_loss_curves

HISTORY = [{"step": s, "total": 1.0 / s, "photo_depth": 0.5 / s, "valid_fraction": 0.4 + 0.1 * s} for s in (1, 2, 3)]


def test_fractions_get_their_own_axis(tmp_path) -> None:  # noqa: ANN001
    fig = loss_figure(HISTORY)
    loss_ax, frac_ax = fig.axes
    assert {line.get_label() for line in loss_ax.get_lines()} == {"total", "photo_depth"}
    assert [line.get_label() for line in frac_ax.get_lines()] == ["valid_fraction"]
    assert loss_ax.get_yscale() == "log" and frac_ax.get_ylim() == (0.0, 1.0)
    assert plot_loss_curves(HISTORY, tmp_path / "loss.png").stat().st_size > 0
    kept = loss_figure([{**h, "keep": 0.01, "keep_fraction": 0.3} for h in HISTORY])  # L_keep's share of pixels too
    assert [line.get_label() for line in kept.axes[1].get_lines()] == ["valid_fraction", "keep_fraction"]
    assert "keep" in {line.get_label() for line in kept.axes[0].get_lines()}


def test_without_fractions_one_axis() -> None:
    fig = loss_figure([{k: v for k, v in h.items() if k != "valid_fraction"} for h in HISTORY])
    assert len(fig.axes) == 1
    with pytest.raises(GeometryInputError, match="at least one step"):
        loss_figure([])


def test_colourise_marks_invalid_and_non_finite_pixels() -> None:
    values = np.array([[0.0, np.nan], [0.05, -0.05]])
    valid = np.array([[True, True], [False, True]])
    out = colourise(values, GAMMA_STYLE, valid)
    assert tuple(out[0, 1]) == INVALID_BGR and tuple(out[1, 0]) == INVALID_BGR
    assert tuple(out[0, 0]) != INVALID_BGR and out.dtype == np.uint8
