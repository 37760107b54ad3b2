"""One table per adaptation target: the parent's metrics against each pose mode's after-values
(and, on KITTI, the depth-only baseline's), then the gate, ground truth, poses and timings."""

from __future__ import annotations

import math
from collections import Counter

from .numbers import finite, mean_std, num, number, pct, pm, span
from .results import KITTI_NOTE
from .runs import BINS, MODES, SEEDS, TARGETS, Runs, metric, values

ROWS = (("gamma_abs_diff", "gamma Abs Diff", 4), ("gamma_delta1", "gamma delta1", 3),
        ("depth_abs_rel", "depth Abs Rel", 3))


def before_cell(group: dict[int, dict], key: str, bin_key: str | None, digits: int) -> tuple[str, float, bool]:
    """The parent's value (the same for every seed of a target), its number, and whether
    the runs agree on it (they must: the evaluation frames and the parent do not change)."""
    v = finite(values(group, "before", key, bin_key))
    if not v:
        return "n/a", math.nan, True
    same = max(v) - min(v) <= 1e-9 * max(1.0, abs(max(v)))
    m = sum(v) / len(v)
    return (number(m, digits) if same else pm(v, digits) + " (differs between runs)"), m, same


def after_cell(group: dict[int, dict], key: str, bin_key: str | None, digits: int, before: float) -> str:
    """Mean ± sd after adaptation, with the change of the mean against the parent's ``before``."""
    vals = values(group, "after", key, bin_key)
    m, _, n = mean_std(vals)
    return "n/a" if n == 0 else pm(vals, digits, len(group)) + pct(before, m)


def verdicts(group: dict[int, dict]) -> Counter:
    """How many runs ground truth calls better / unchanged / worse."""
    return Counter(r.get("ground_truth_verdict") for r in group.values())


def gate_counts(group: dict[int, dict]) -> tuple[int, int, int, int, int, int]:
    """(accepted, gated runs, better runs accepted, better runs, worse runs rejected, worse runs)."""
    gated = [r for r in group.values() if r.get("gate") is not None]
    acc = sum(bool(r["gate"]["passed"]) for r in gated)
    better = [r for r in gated if r.get("ground_truth_verdict") == "better"]
    worse = [r for r in gated if r.get("ground_truth_verdict") == "worse"]
    return (acc, len(gated), sum(bool(r["gate"]["passed"]) for r in better), len(better),
            sum(not r["gate"]["passed"] for r in worse), len(worse))


def pose_estimation_of(run: dict) -> dict | None:
    """The run's pose-estimation pairs kept and dropped, over its clips (None for given poses)."""
    clips = (run.get("source") or {}).get("clips") or []
    ests = [c.get("pose_estimation") for c in clips if isinstance(c.get("pose_estimation"), dict)]
    if not ests:
        return None
    reasons: Counter = Counter()
    for e in ests:
        reasons.update(e.get("dropped_reasons") or {})
    return {"pairs_ok": sum(e.get("pairs_ok", 0) for e in ests),
            "pairs_dropped": sum(e.get("pairs_dropped", 0) for e in ests), "reasons": reasons}


def pose_cell(group: dict[int, dict]) -> str:
    """Pairs kept / dropped per run and why they were dropped, the runs of a mode together."""
    ests = [pose_estimation_of(r) for r in group.values()]
    if not ests or all(e is None for e in ests):
        return "given (ground-truth) poses" if group else "n/a"
    ests = [e for e in ests if e is not None]
    reasons: Counter = Counter()
    for e in ests:
        reasons.update(e["reasons"])
    why = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items()))
    return (f"{span([e['pairs_ok'] for e in ests])} ok / {span([e['pairs_dropped'] for e in ests])} dropped"
            + (f"; reasons, all runs together: {why}" if why else ""))


def source_cell(group: dict[int, dict]) -> str:
    """Training / held-out triplets per run."""
    tr = [num((r.get("source") or {}).get("train_triplets")) for r in group.values()]
    ho = [num((r.get("source") or {}).get("heldout_triplets")) for r in group.values()]
    return "n/a" if not finite(tr) else f"{span(tr)} / {span(ho)}"


def steps_cell(group: dict[int, dict]) -> str:
    """Steps applied of those asked for (fewer when training stopped early)."""
    if not group:
        return "n/a"
    return (f"{span([num(r.get('applied_steps')) for r in group.values()])} of "
            f"{span([num(r.get('steps')) for r in group.values()])}")


def target_table(runs: Runs, target: str) -> list[str]:
    """The subsection of one target: its table and the notes on how it was scored."""
    groups = [(mode, runs.get(("gfm", target, mode), {})) for mode in MODES]
    baseline = runs.get(("baseline", target, "given"), {}) if target == "kitti" else {}
    allruns = {(m, s): r for m, g in groups for s, r in g.items()}
    if not allruns and not baseline:
        return [f"### {TARGETS[target]}", "", "No runs yet (0 of "
                f"{len(MODES) * len(SEEDS)}).", ""]
    parent = {i: r for i, r in enumerate(allruns.values())}
    header = ["metric", "before (parent)"] + [f"{m} poses, after ({len(g)} of {len(SEEDS)} runs)" for m, g in groups]
    if target == "kitti":
        header += ["depth-only + RANSAC: before", f"... after, given poses ({len(baseline)} of {len(SEEDS)} runs)"]
    out = [f"### {TARGETS[target]}", ""]
    everything = list(parent.values()) + list(baseline.values())
    frames = finite([metric(r, "before", "frames") for r in everything])
    gt = {str(r.get("before", {}).get("gt_gamma")) for r in everything}
    out += [f"Evaluated on {span(frames)} frames the adaptation never saw (ground-truth gamma: "
            f"{'/'.join(sorted(gt))}). After-values: mean ± std over seeds; the change in "
            "brackets is of the mean against the parent. The parent's values are the same for every seed "
            "(one parent, fixed evaluation frames); a note below the table says if any run disagrees.", ""]
    out += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    disagree = []
    rows = [(k, f"{name}, {BINS[b]}", b, d) for k, name, d in ROWS for b in BINS]
    rows.append(("normal_error_deg", "road normal error (deg)", None, 2))
    for key, label, bin_key, digits in rows:
        bcell, bval, same = before_cell(parent, key, bin_key, digits)
        if not same:
            disagree.append(label)
        cells = [label, bcell] + [after_cell(g, key, bin_key, digits, bval) for _, g in groups]
        if target == "kitti":
            bb, bbval, _ = before_cell(baseline, key, bin_key, digits)
            cells += [bb, after_cell(baseline, key, bin_key, digits, bbval)]
        out.append("| " + " | ".join(cells) + " |")
    gate_row, better_row, worse_row, truth_row = [], [], [], []
    for _, g in groups:
        acc, n, bacc, nb, wrej, nw = gate_counts(g)
        v = verdicts(g)
        gate_row.append(f"{acc}/{n} accepted" if n else "n/a")
        truth_row.append(f"{v['better']} / {v['unchanged']} / {v['worse']}" if g else "n/a")
        better_row.append("n/a" if not n else f"{bacc}/{nb}" if nb else "none better")
        worse_row.append("n/a" if not n else f"{wrej}/{nw}" if nw else "none worse")
    bv = verdicts(baseline)
    extra = [("gate decision", gate_row, ["", "no gate"]),
             ("ground truth: better / unchanged / worse", truth_row,
              ["", f"{bv['better']} / {bv['unchanged']} / {bv['worse']}" if baseline else "n/a"]),
             ("gate accepted the better runs", better_row, ["", ""]),
             ("gate rejected the worse runs", worse_row, ["", ""]),
             ("pose pairs ok / dropped (per run)", [pose_cell(g) for _, g in groups], ["", pose_cell(baseline)]),
             ("train / held-out triplets", [source_cell(g) for _, g in groups], ["", ""]),
             ("applied steps", [steps_cell(g) for _, g in groups],
              ["", span([num(r.get("steps")) for r in baseline.values()]) if baseline else "n/a"]),
             ("pose estimation + preparation, s per run",
              [pm([num(r.get("prepare_s")) for r in g.values()], 0) for _, g in groups], ["", ""]),
             ("adaptation wall time, s per run",
              [pm([num(r.get("adapt_wall_s")) for r in g.values()], 0) for _, g in groups],
              ["", pm([num(r.get("adapt_wall_s")) for r in baseline.values()], 0)])]
    for label, cells, base_cells in extra:
        row = [label, ""] + cells + (base_cells if target == "kitti" else [])
        out.append("| " + " | ".join(row) + " |")
    out.append("")
    if disagree:
        out += [f"Note: the before-values of {', '.join(disagree)} differ between runs (they should not).", ""]
    if target == "kitti":
        out += ["Normal error on KITTI: the predicted road normal against the normal of a RANSAC plane fitted "
                "to each frame's LiDAR road points (for the depth-only baseline: the plane RANSAC fits to its "
                "predicted depth). Gamma ground truth is that RANSAC plane too, with its own ~0.01 error "
                "(see Limits). " + KITTI_NOTE, ""]
    else:
        out += ["Normal error: the predicted road normal against the synthetic world's exact normal.", ""]
    return out
