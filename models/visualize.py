"""Pictures of gamma, depth and height, point clouds, and loss curves.

Maps are colourised with *fixed* colour maps and value ranges (so two PNGs of the same
quantity can be compared by eye) and saved with a labelled colour bar to their right.
Invalid pixels are drawn mid-grey.

Convention:
    - Input maps are ``(H, W)`` float arrays (numpy); images on disk are 8-bit BGR PNGs
      written with OpenCV.
    - Gamma is dimensionless, depth is z-depth in metres, height is metres above the road.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from models.checks import GeometryInputError

if TYPE_CHECKING:  # matplotlib loads only when a figure is drawn
    from matplotlib.figure import Figure

__all__ = [
    "DEPTH_STYLE",
    "GAMMA_STYLE",
    "HEIGHT_STYLE",
    "INVALID_BGR",
    "MapStyle",
    "colourise",
    "loss_figure",
    "plot_loss_curves",
    "save_map_png",
    "write_ply",
]

INVALID_BGR = (128, 128, 128)
"""Colour of pixels without a value."""


@dataclass(frozen=True)
class MapStyle:
    """How one quantity is drawn.

    Attributes:
        cmap: matplotlib colour-map name.
        vmin, vmax: value range mapped onto the colour map (values outside are clipped).
        label: colour-bar title, with units.
        log: map ``log(value)`` linearly (needs ``vmin > 0``); the colour bar still shows values.
    """

    cmap: str
    vmin: float
    vmax: float
    label: str
    log: bool = False

    def __post_init__(self) -> None:
        if not self.vmax > self.vmin:
            raise GeometryInputError(f"vmin/vmax: need vmax > vmin, got {self.vmin}, {self.vmax}")
        if self.log and not self.vmin > 0:
            raise GeometryInputError(f"vmin: a log colour scale needs vmin > 0, got {self.vmin}")

    def normalise(self, values: np.ndarray) -> np.ndarray:
        """Values -> ``[0, 1]`` positions on the colour map (clipped; non-finite -> 0)."""
        v = np.nan_to_num(np.asarray(values, dtype=np.float64))
        if self.log:
            lo, hi = np.log(self.vmin), np.log(self.vmax)
            t = (np.log(np.clip(v, self.vmin, self.vmax)) - lo) / (hi - lo)
        else:
            t = (v - self.vmin) / (self.vmax - self.vmin)
        return np.clip(t, 0.0, 1.0)

    def value_at(self, t: float) -> float:
        """Inverse of :meth:`normalise` for a colour-bar position ``t`` in ``[0, 1]``."""
        if self.log:
            return float(np.exp(np.log(self.vmin) + t * (np.log(self.vmax) - np.log(self.vmin))))
        return self.vmin + t * (self.vmax - self.vmin)


GAMMA_STYLE = MapStyle("RdBu_r", -0.05, 0.05, "gamma")
"""Diverging around the road (white = 0, red above, blue below), saturating at |gamma| 0.05."""
DEPTH_STYLE = MapStyle("magma_r", 1.0, 80.0, "depth [m]", log=True)
"""1 to 80 m (the evaluation cap) on a log scale: near is bright, far is dark."""
HEIGHT_STYLE = MapStyle("RdBu_r", -0.2, 0.2, "height [m]")
"""Diverging around the road, saturating at +-20 cm (speed bumps and potholes stay visible)."""


def _lut(cmap: str) -> np.ndarray:
    """``(256, 3)`` uint8 BGR table of a matplotlib colour map."""
    from matplotlib import colormaps

    try:
        rgba = colormaps[cmap](np.linspace(0.0, 1.0, 256))
    except KeyError as err:
        raise GeometryInputError(f"cmap: unknown colour map {cmap!r}") from err
    return (rgba[:, 2::-1] * 255.0 + 0.5).astype(np.uint8)


def colourise(values: np.ndarray, style: MapStyle, valid: np.ndarray | None = None) -> np.ndarray:
    """Map values through a fixed colour map.

    Args:
        values: ``(H, W)`` float array.
        style: colour map and value range.
        valid: optional ``(H, W)`` bool; invalid and non-finite pixels become :data:`INVALID_BGR`.

    Return:
        ``(H, W, 3)`` uint8 BGR image.

    Example:
        >>> colourise(np.zeros((2, 3)), GAMMA_STYLE).shape
        (2, 3, 3)
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise GeometryInputError(f"values: expected shape (H, W), got {values.shape}")
    ok = np.isfinite(values)
    if valid is not None:
        if np.shape(valid) != values.shape:
            raise GeometryInputError(f"valid: expected shape {values.shape}, got {np.shape(valid)}")
        ok &= np.asarray(valid, dtype=bool)
    idx = np.rint(style.normalise(values) * 255.0).astype(np.uint8)
    out = _lut(style.cmap)[idx]
    out[~ok] = INVALID_BGR
    return out


def _colour_bar(height: int, style: MapStyle) -> np.ndarray:
    """A vertical colour bar (max at the top) with min/mid/max labels, ``(height, w, 3)`` BGR."""
    bar_w, text_w = 12, 64
    ramp = np.linspace(1.0, 0.0, height)[:, None].repeat(bar_w, axis=1)
    bar = np.full((height, bar_w + text_w, 3), 255, dtype=np.uint8)
    bar[:, :bar_w] = _lut(style.cmap)[np.rint(ramp * 255.0).astype(np.uint8)]
    scale = max(0.3, min(0.45, height / 300.0))
    ticks = [(style.value_at(1.0), 0), (style.value_at(0.5), height // 2), (style.value_at(0.0), height - 1)]
    for value, row in ticks:
        y = int(np.clip(row + 4, 10, height - 3))
        cv2.putText(bar, f"{value:.3g}", (bar_w + 3, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def save_map_png(path: str | os.PathLike[str], values: np.ndarray, style: MapStyle, valid: np.ndarray | None = None) -> Path:
    """Write a colourised map with its colour bar and title as a PNG.

    Args:
        path: output file (parent directories are created).
        values: ``(H, W)`` float array.
        style: colour map, range and label.
        valid: optional ``(H, W)`` bool mask of pixels with a value.

    Return:
        The path written. The PNG is ``(H + 16, W + 76, 3)``: a 16 px title strip above,
        a 76 px colour bar to the right.
    """
    img = colourise(values, style, valid)
    h, w = img.shape[:2]
    body = np.concatenate([img, _colour_bar(h, style)], axis=1)
    title = np.full((16, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(title, style.label, (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), np.concatenate([title, body], axis=0)):
        raise OSError(f"could not write {out}")
    return out


def write_ply(path: str | os.PathLike[str], points: np.ndarray, colours: np.ndarray | None = None) -> Path:
    """Write a binary little-endian PLY point cloud.

    Args:
        path: output ``.ply`` file (parent directories are created).
        points: ``(N, 3)`` finite float points (m); written as float32 ``x y z``.
        colours: optional ``(N, 3)`` uint8 **RGB** per point (``red green blue`` properties).

    Return:
        The path written.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GeometryInputError(f"points: expected shape (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise GeometryInputError("points: contains inf or NaN")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colours is not None:
        colours = np.asarray(colours)
        if colours.shape != pts.shape or colours.dtype != np.uint8:
            raise GeometryInputError(f"colours: expected uint8 of shape {pts.shape}, got {colours.dtype} {colours.shape}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(pts.shape[0], dtype=fields)
    for i, axis in enumerate("xyz"):
        rows[axis] = pts[:, i]
    if colours is not None:
        for i, name in enumerate(("red", "green", "blue")):
            rows[name] = colours[:, i]
    props = "".join(
        f"property {'float' if t == '<f4' else 'uchar'} {name}\n" for name, t in fields
    )
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {pts.shape[0]}\n{props}end_header\n"
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rows.tobytes())
    return out


def plot_loss_curves(history: Sequence[Mapping[str, float]], path: str | os.PathLike[str], **options: Any) -> Path:
    """Write :func:`loss_figure` of ``history`` (same ``options``) as a PNG; returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    loss_figure(history, **options).savefig(out)
    return out


def loss_figure(
    history: Sequence[Mapping[str, float]],
    keys: Sequence[str] | None = None,
    title: str = "training losses",
    fractions: Sequence[str] = ("valid_fraction", "keep_fraction"),
) -> Figure:
    """Plot loss terms against the step (log y axis where all values are positive), and
    diagnostics that are fractions, not losses, in a panel of their own below.

    Args:
        history: one mapping per step with a ``"step"`` entry and one entry per loss term
            (the ``TrainSummary.history`` of :mod:`adaptation.training`).
        keys: loss terms to draw (default: every key except ``"step"`` and ``fractions``).
        title: plot title.
        fractions: keys in ``[0, 1]`` (e.g. the share of pixels with a valid warp) drawn in
            the lower panel on a linear ``[0, 1]`` axis; the panel is left out when none is there.

    Return:
        The matplotlib figure (the loss axes first).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not history:
        raise GeometryInputError("history: expected at least one step")
    keys = list(keys) if keys is not None else [k for k in history[0] if k != "step" and k not in fractions]
    shown_fractions = [k for k in fractions if k in history[0] and k not in keys]
    steps = [float(h.get("step", i + 1)) for i, h in enumerate(history)]
    fig = Figure(figsize=(6, 5.5 if shown_fractions else 4), dpi=100)
    FigureCanvasAgg(fig)
    if shown_fractions:
        ax, ax_frac = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
        for key in shown_fractions:
            ax_frac.plot(steps, [float(h.get(key, np.nan)) for h in history], label=key)
        ax_frac.set_ylim(0.0, 1.0)
        ax_frac.set_ylabel("fraction")
        ax_frac.set_xlabel("step")
        ax_frac.grid(True, alpha=0.3)
        ax_frac.legend(fontsize=8)
    else:
        ax = fig.add_subplot()
        ax.set_xlabel("step")
    positive = True
    for key in keys:
        ys = np.array([float(h.get(key, np.nan)) for h in history])
        positive &= bool(np.all(ys[np.isfinite(ys)] > 0))
        ax.plot(steps, ys, label=key)
    if positive:
        ax.set_yscale("log")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
