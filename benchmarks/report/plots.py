"""The adaptation section's two figures (docs/img/): before / after by pose mode, and the KITTI
loss curves."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .numbers import finite, mean_std, num  # noqa: E402
from .runs import BINS, MODES, TARGETS, Runs, values  # noqa: E402

COLOURS = {"before": "#999999", "given": "#2a7f62", "estimated": "#3b6fb6", "learned": "#d4742c",
           "baseline before": "#cccccc", "baseline after": "#8c4b9e"}


LEGEND = {"before": "GfM before (parent)", "given": "given poses, after", "estimated": "estimated poses, after",
          "learned": "learned poses, after", "baseline before": "depth-only + RANSAC before",
          "baseline after": "depth-only + RANSAC after (given)"}


def modes_plot(runs: Runs, path: Path) -> None:
    series = ["before", *MODES, "baseline before", "baseline after"]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.6))
    for row, (key, name) in enumerate((("gamma_abs_diff", "gamma Abs Diff"), ("depth_abs_rel", "depth Abs Rel"))):
        for col, bin_key in enumerate(BINS):
            ax = axes[row][col]
            width = 0.8 / len(series)
            for si, label in enumerate(series):
                xs, ys, errs, points = [], [], [], []
                for ti, target in enumerate(TARGETS):
                    if label.startswith("baseline"):
                        group = runs.get(("baseline", target, "given"), {})
                        phase = label.split()[1]
                    elif label == "before":
                        group = {s: r for m in MODES for s, r in runs.get(("gfm", target, m), {}).items()}
                        phase = "before"
                    else:
                        group, phase = runs.get(("gfm", target, label), {}), "after"
                    vals = finite(values(group, phase, key, bin_key))
                    if not vals:
                        continue
                    m, s, _ = mean_std(vals)
                    x = ti + (si - (len(series) - 1) / 2) * width
                    xs.append(x)
                    ys.append(m)
                    errs.append(0 if phase == "before" else s)
                    points += [(x, v) for v in vals] if phase == "after" else []
                if xs:
                    ax.bar(xs, ys, width, yerr=errs if any(errs) else None, capsize=2, color=COLOURS[label],
                           label=LEGEND[label])
                    if points:
                        ax.plot([p[0] for p in points], [p[1] for p in points], "k.", ms=2.5)
            ax.set_yscale("log")
            ax.set_xticks(range(len(TARGETS)), [t if t != "kitti" else "KITTI 04" for t in TARGETS], fontsize=8)
            ax.set_title(f"{name}, {BINS[bin_key]}", fontsize=9)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.015))
    fig.suptitle("Adaptation by pose mode: after = mean ± std over seeds (dots: single seeds), log scale",
                 fontsize=9)
    fig.text(0.01, 0.005, "KITTI: Geiger et al., IJRR 2013, CC BY-NC-SA 3.0", fontsize=6)
    fig.tight_layout(rect=(0, 0.07, 1, 0.97))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def kitti_loss_plot(runs: Runs, path: Path) -> None:
    fig, axes = plt.subplots(1, len(MODES), figsize=(11, 3.2), sharex=True)
    for ax, mode in zip(axes, MODES):
        for seed, r in sorted(runs.get(("gfm", "kitti", mode), {}).items()):
            curve = [num(x) for x in r.get("loss_curve") or []]
            if curve:
                ax.plot(range(1, len(curve) + 1), curve, lw=0.9, label=f"seed {seed}")
        ax.set_title(f"KITTI 04, {mode} poses", fontsize=9)
        ax.set_xlabel("adaptation step")
        if ax.has_data():
            ax.legend(fontsize=7)
    axes[0].set_ylabel("self-supervised loss (total)")
    fig.text(0.01, 0.01, "adapted on KITTI odometry 04 frames 0-40; KITTI: Geiger et al., IJRR 2013, "
             "CC BY-NC-SA 3.0", fontsize=6)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
