"""The gate's checks, value against threshold, for one run per target and pose mode, and every
rejected run with the gate's reasons."""

from __future__ import annotations

import math

from .numbers import num
from .runs import MODES, TARGETS, Runs, first_seed


def gate_section(runs: Runs) -> list[str]:
    out = ["### Gate checks", "",
           "Each check's value / threshold and the decision (ok / FAIL) for one run per target and pose mode "
           "(the lowest seed present, normally seed 0). Checks and thresholds: `adaptation.gate.GateConfig`; "
           "each check's `detail` in the JSON gives the parent's value too. How to read a row: "
           "`finite_weights` / `finite_outputs` count non-finite tensors / outputs (must be 0); `weights_changed` "
           "counts changed tensors (must be > 0); `photometric` is the relative held-out photometric gain over the "
           "parent (must exceed the threshold); `plane_height` is the camera height the RANSAC road plane of the "
           "predicted road implies, as a ratio to the configured one (|ratio - 1| must be within the threshold); "
           "`normal`, `plane_normal` (deg), `road_gamma_flat` and the two canary errors must not exceed theirs "
           "(the canary limits are the parent's error x (1 + margin) + floor). Worst held-out frame for the "
           "per-frame checks.", ""]
    for target, title in TARGETS.items():
        picks = [(mode, first_seed(runs.get(("gfm", target, mode), {}))) for mode in MODES]
        picks = [(m, p) for m, p in picks if p is not None and p[1].get("gate")]
        if not picks:
            continue
        names = []
        for _, (_, r) in picks:
            for c in r["gate"]["checks"]:
                if c["name"] not in names:
                    names.append(c["name"])
        out += [f"#### {title}", "", "| check | " + " | ".join(f"{m} (seed {s})" for m, (s, _) in picks) + " |",
                "|---" * (len(picks) + 1) + "|"]
        for name in names:
            cells = []
            for _, (_, r) in picks:
                c = next((c for c in r["gate"]["checks"] if c["name"] == name), None)
                if c is None:
                    cells.append("n/a")
                    continue
                cells.append(f"{gnum(c.get('value'))} / {gnum(c.get('threshold'))} {'ok' if c['passed'] else '**FAIL**'}")
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("| **decision** | " + " | ".join("accepted" if r["gate"]["passed"] else "**rejected**"
                                                     for _, (_, r) in picks) + " |")
        out.append("")
    rejected = [(t, m, s, r) for (k, t, m), g in sorted(runs.items()) if k == "gfm"
                for s, r in sorted(g.items()) if r.get("gate") and not r["gate"]["passed"]]
    out += ["Rejected runs (all seeds) and the gate's reasons:", ""]
    out += [f"- {t}/{m}/seed{s} (ground truth: {r.get('ground_truth_verdict')}): " + "; ".join(r["gate"]["reasons"])
            for t, m, s, r in rejected] or ["- none"]
    return out + [""]


def gnum(x: object) -> str:
    """A check's value or threshold as recorded: a number to 4 significant digits, else as it is."""
    v = num(x)
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    return f"{v:.4g}" if math.isfinite(v) else str(x)
