"""The adaptation runs (``adaptation/*.json``, one per run of ``adaptation_benchmark.py``): which
the report expects, loading them, and reading one metric out of them."""

from __future__ import annotations

import json
import re
from pathlib import Path

from benchmarks_common import RESULTS

from .numbers import num

ADAPTATION = RESULTS / "adaptation"
TARGETS = {"low-pitched-bumpy": "low-pitched-bumpy (synthetic, held out)",
           "high-wide-potholes": "high-wide-potholes (synthetic, held out)",
           "kitti": "KITTI odometry 04 (real, LiDAR ground truth)"}
MODES = ("given", "estimated", "learned")
SEEDS = (0, 1, 2)
BINS = {"le80m": "80 m", "le20m": "<= 20 m"}
RUN_NAME = re.compile(r"^(gfm|baseline)-(.+)-(given|estimated|learned)-seed(\d+)\.json$")

Runs = dict[tuple[str, str, str], dict[int, dict]]
"""(kind 'gfm' | 'baseline', target, mode) -> seed -> the run's JSON."""


def load_runs(directory: Path = ADAPTATION) -> Runs:
    """Every full-adaptation run in ``directory``, keyed by what its file name says it is."""
    runs: Runs = {}
    for path in sorted(directory.glob("*.json")):
        m = RUN_NAME.match(path.name)
        if not m:
            continue
        try:
            run = json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # written atomically; a file that does not parse is not a result
        runs.setdefault((m[1], m[2], m[3]), {})[int(m[4])] = run
    return runs


def metric(run: dict, phase: str, key: str, bin_key: str | None = None) -> float:
    """``run[phase][bin_key][key]`` (``run[phase][key]`` without a bin), NaN where absent."""
    part = run.get(phase) or {}
    return num((part.get(bin_key) or {}).get(key)) if bin_key else num(part.get(key))


def values(group: dict[int, dict], phase: str, key: str, bin_key: str | None = None) -> list[float]:
    """That metric for each seed of a group, in seed order."""
    return [metric(r, phase, key, bin_key) for _, r in sorted(group.items())]


def first_seed(group: dict[int, dict]) -> tuple[int, dict] | None:
    """The lowest seed's run: the one shown where a table has room for one run per mode."""
    return min(group.items()) if group else None
