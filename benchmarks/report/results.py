"""The JSON files of ``benchmarks/results/`` that one section each reads, and the licence note
that every number derived from KITTI carries."""

from __future__ import annotations

import json

from benchmarks_common import RESULTS

KITTI_NOTE = ("KITTI data: Geiger et al., \"Vision meets Robotics: The KITTI Dataset\", IJRR 2013, "
              "CC BY-NC-SA 3.0; numbers and plots derived from it are under the same licence.")


def load(name: str) -> dict | None:
    """``NAME.json``, or None before its benchmark has run (its section is then left out)."""
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def merged_base_models() -> dict | None:
    """base_models*.json: one file per comparison run, merged by model name."""
    parts = [json.loads(p.read_text()) for p in sorted(RESULTS.glob("base_models*.json"))]
    if not parts:
        return None
    return {"held_out_domains": parts[0]["held_out_domains"],
            "models": {k: v for part in parts for k, v in part["models"].items()}}
