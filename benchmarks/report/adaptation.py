"""The section "Adaptation, pose modes side by side": how the runs were made, then a table per
target, the plots, the goals, the gate and every run."""

from __future__ import annotations

from pathlib import Path

from .every_run import all_runs_section
from .gate_checks import gate_section
from .goals import goals_section
from .kitti_normals import kitti_normals_section
from .plots import kitti_loss_plot, modes_plot
from .runs import MODES, SEEDS, TARGETS, Runs
from .targets import target_table

COMMANDS = (
    "OMP_NUM_THREADS=1 python benchmarks/adaptation_benchmark.py --gfm models/weights/gfm-effnet-lite0-synthetic.safetensors "
    "--targets kitti --baseline models/weights/depth-lite-mono-8m.safetensors --steps 100",
    "OMP_NUM_THREADS=1 python benchmarks/adaptation_benchmark.py --gfm models/weights/gfm-effnet-lite0-synthetic.safetensors "
    "--targets low-pitched-bumpy high-wide-potholes --steps 100",
)


def adaptation_section(runs: Runs, img: Path) -> list[str]:
    """The section, its subsections and its plots (written into ``img``, where the
    document's image links point)."""
    present = sum(len(g) for g in runs.values())
    expected = (len(TARGETS) * len(MODES) + 1) * len(SEEDS)
    out = ["## Adaptation, pose modes side by side", "",
           "Each run (`--adapt-mode full`: every weight; the adapter runs are in the next section) adapts the "
           "synthetic-only base `gfm-effnet-lite0-synthetic` (320x96 input; the default before the "
           "self-supervised real-data phase on KITTI 04 frames 0-40, which the shipped default has seen: its "
           "own runs are in `benchmarks/results/adaptation-real-phase-base/` and `docs/MODEL_CARD.md`) for 100 steps through "
           "`adaptation.adapt.adapt` (the code `gfm adapt` and the service worker run: triplet source, loop, "
           "gate), with ground-truth (*given*), *estimated* (`adaptation.pose_estimation`) or *learned* poses "
           "(a PoseNet anchored to the estimated metric poses), seeds 0, 1, 2. Synthetic targets adapt on a "
           "24-frame clip of world seed 100 + seed and are scored on world seed 999; KITTI adapts on odometry "
           "04 frames 0-40 and is scored on frames 41-50 against LiDAR (Eigen crop, 80 m cap). The depth-only "
           "baseline (`depth-lite-mono-8m` + RANSAC gamma) is adapted on KITTI with given poses through the "
           "same loop (it has no gate). Commands (2-core CPU, no GPU, one thread per process, the two run side "
           "by side):", "", "```", *COMMANDS, "```", "",
           f"Runs present: {present} of {expected}. Raw results: `benchmarks/results/adaptation/`.", ""]
    for target in TARGETS:
        out += target_table(runs, target)
    modes_plot(runs, img / "adaptation-modes.png")
    kitti_loss_plot(runs, img / "adaptation-loss-kitti.png")
    out += ["![before/after by pose mode](img/adaptation-modes.png)", "",
            "![KITTI loss curves](img/adaptation-loss-kitti.png)", ""]
    out += goals_section(runs) + gate_section(runs) + kitti_normals_section(runs) + all_runs_section(runs)
    return out
