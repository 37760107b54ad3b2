"""Turn benchmarks/results/ into docs/BENCHMARKS.md and its PNG plots (docs/img/).

    python benchmarks/write_report.py

Every number in the report is read from the JSON files the benchmark scripts wrote:
``adaptation/*.json`` (one file per adaptation run, ``benchmarks/adaptation_benchmark.py``),
``poses.json``, ``load_faults.json``, ``base_models*.json``, ``resolution.json``, ``speed.json`` and
``service_latency.json``. Runs that are missing are reported as missing ("n of 3 runs");
spreads are the sample standard deviation over seeds. The goals are checked here, each
with the numbers it was decided on.
"""

from __future__ import annotations

import json
import math
import re
import statistics
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from benchmarks_common import RESULTS  # noqa: E402
from report_fleet import adapter_section, clip_section, fleet_section  # noqa: E402
from report_storage import soak_section  # noqa: E402

DOCS = Path(__file__).resolve().parents[1] / "docs"
IMG = DOCS / "img"
ADAPTATION = RESULTS / "adaptation"

TARGETS = {"low-pitched-bumpy": "low-pitched-bumpy (synthetic, held out)",
           "high-wide-potholes": "high-wide-potholes (synthetic, held out)",
           "kitti": "KITTI odometry 04 (real, LiDAR ground truth)"}
MODES = ("given", "estimated", "learned")
SEEDS = (0, 1, 2)
BINS = {"le80m": "80 m", "le20m": "<= 20 m"}
ROWS = (("gamma_abs_diff", "gamma Abs Diff", 4), ("gamma_delta1", "gamma delta1", 3),
        ("depth_abs_rel", "depth Abs Rel", 3))
NOISE = 0.02  # the benchmark's "unchanged" band (adaptation_benchmark.NOISE)
KITTI_NOTE = ("KITTI data: Geiger et al., \"Vision meets Robotics: The KITTI Dataset\", IJRR 2013, "
              "CC BY-NC-SA 3.0; numbers and plots derived from it are under the same licence.")
COMMANDS = (
    "OMP_NUM_THREADS=1 python benchmarks/adaptation_benchmark.py --targets kitti "
    "--baseline models/weights/depth-lite-mono-8m.safetensors --steps 100",
    "OMP_NUM_THREADS=1 python benchmarks/adaptation_benchmark.py --targets low-pitched-bumpy "
    "high-wide-potholes --steps 100",
)
RUN_NAME = re.compile(r"^(gfm|baseline)-(.+)-(given|estimated|learned)-seed(\d+)\.json$")


def load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def merged_base_models() -> dict | None:
    """base_models*.json: one file per comparison run, merged by model name."""
    parts = [json.loads(p.read_text()) for p in sorted(RESULTS.glob("base_models*.json"))]
    if not parts:
        return None
    return {"held_out_domains": parts[0]["held_out_domains"],
            "models": {k: v for part in parts for k, v in part["models"].items()}}


def fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None or x != x else f"{x:.{digits}f}"


# ---------------------------------------------------------------- adaptation runs
Runs = dict[tuple[str, str, str], dict[int, dict]]
"""(kind 'gfm' | 'baseline', target, mode) -> seed -> the run's JSON."""


def load_runs(directory: Path = ADAPTATION) -> Runs:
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


def num(x: object) -> float:
    """A JSON number, or NaN for null / missing / non-numbers."""
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def finite(values: list[float]) -> list[float]:
    return [v for v in values if math.isfinite(v)]


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (n - 1; 0 for one value) and n over the finite values."""
    v = finite(values)
    if not v:
        return math.nan, math.nan, 0
    m = sum(v) / len(v)
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return m, s, len(v)


def number(x: float, digits: int) -> str:
    if not math.isfinite(x):
        return "n/a"
    return f"{x:.3g}" if abs(x) >= 100 else f"{x:.{digits}f}"


def pm(values: list[float], digits: int, expected: int | None = None) -> str:
    """'mean ± std' (n shown where it differs from ``expected``; non-finite runs counted)."""
    m, s, n = mean_std(values)
    if n == 0:
        return "n/a"
    text = number(m, digits) if n == 1 else f"{number(m, digits)} ± {number(s, digits)}"
    bad = len(values) - n
    if expected is not None and n != expected:
        text += f", n={n}"
    if bad:
        text += f", {bad} non-finite"
    return text


def pct(before: float, after: float) -> str:
    if not (math.isfinite(before) and math.isfinite(after)) or before == 0:
        return ""
    return f" ({100 * (after - before) / abs(before):+.0f} %)"


def metric(run: dict, phase: str, key: str, bin_key: str | None = None) -> float:
    part = run.get(phase) or {}
    return num((part.get(bin_key) or {}).get(key)) if bin_key else num(part.get(key))


def values(group: dict[int, dict], phase: str, key: str, bin_key: str | None = None) -> list[float]:
    return [metric(r, phase, key, bin_key) for _, r in sorted(group.items())]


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
    vals = values(group, "after", key, bin_key)
    m, _, n = mean_std(vals)
    return "n/a" if n == 0 else pm(vals, digits, len(group)) + pct(before, m)


def verdicts(group: dict[int, dict]) -> Counter:
    return Counter(r.get("ground_truth_verdict") for r in group.values())


def gate_counts(group: dict[int, dict]) -> tuple[int, int, int, int, int, int]:
    """(accepted, gated runs, better runs accepted, better runs, worse runs rejected, worse runs)."""
    gated = [r for r in group.values() if r.get("gate") is not None]
    acc = sum(bool(r["gate"]["passed"]) for r in gated)
    better = [r for r in gated if r.get("ground_truth_verdict") == "better"]
    worse = [r for r in gated if r.get("ground_truth_verdict") == "worse"]
    return (acc, len(gated), sum(bool(r["gate"]["passed"]) for r in better), len(better),
            sum(not r["gate"]["passed"] for r in worse), len(worse))


def span(vals: list[float], digits: int = 0) -> str:
    v = finite(vals)
    if not v:
        return "n/a"
    lo, hi = min(v), max(v)
    return f"{lo:.{digits}f}" if lo == hi else f"{lo:.{digits}f}-{hi:.{digits}f}"


def pose_estimation_of(run: dict) -> dict | None:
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
    tr = [num((r.get("source") or {}).get("train_triplets")) for r in group.values()]
    ho = [num((r.get("source") or {}).get("heldout_triplets")) for r in group.values()]
    return "n/a" if not finite(tr) else f"{span(tr)} / {span(ho)}"


def steps_cell(group: dict[int, dict]) -> str:
    if not group:
        return "n/a"
    return (f"{span([num(r.get('applied_steps')) for r in group.values()])} of "
            f"{span([num(r.get('steps')) for r in group.values()])}")


def target_table(runs: Runs, target: str) -> list[str]:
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


def mean_of(group: dict[int, dict], phase: str, key: str, bin_key: str | None = "le80m") -> float:
    return mean_std(values(group, phase, key, bin_key))[0]


def status(ok: bool | None) -> str:
    return "n/a (missing runs)" if ok is None else ("PASS" if ok else "FAIL")


def goals_section(runs: Runs) -> list[str]:
    out = ["### Goals check (issue 8)", "",
           "Means over the seeds present (n given); 80 m bin unless stated. A goal on missing runs is "
           "n/a, not PASS.", ""]
    kg = runs.get(("gfm", "kitti", "given"), {})
    ke = runs.get(("gfm", "kitti", "estimated"), {})
    base = runs.get(("baseline", "kitti", "given"), {})

    # (a) estimated-pose depth improvement >= 80 % of the given-pose one
    if kg and ke:
        gb, ga = mean_of(kg, "before", "depth_abs_rel"), mean_of(kg, "after", "depth_abs_rel")
        eb, ea = mean_of(ke, "before", "depth_abs_rel"), mean_of(ke, "after", "depth_abs_rel")
        gi, ei = gb - ga, eb - ea
        ratio = ei / gi if gi > 0 else math.nan
        ok = gi > 0 and ratio >= 0.8
        paired = []
        for seed in sorted(set(kg) & set(ke)):
            g = metric(kg[seed], "before", "depth_abs_rel", "le80m") - metric(kg[seed], "after", "depth_abs_rel", "le80m")
            e = metric(ke[seed], "before", "depth_abs_rel", "le80m") - metric(ke[seed], "after", "depth_abs_rel", "le80m")
            paired.append(f"seed {seed} {100 * e / g:.0f} %" if g > 0 else f"seed {seed} n/a")
        out.append(f"- (a) KITTI depth Abs Rel improvement, estimated vs given poses: given {gb:.3f} -> {ga:.3f} "
                   f"({-gi:+.3f}, n={len(kg)}), estimated {eb:.3f} -> {ea:.3f} ({-ei:+.3f}, n={len(ke)}); "
                   + (f"estimated achieves {100 * ratio:.0f} % of the given-pose improvement (goal >= 80 %"
                      + (f"; same seed paired: {', '.join(paired)}" if len(paired) > 1 else "") + ")"
                      if gi > 0 else "the given-pose runs did not improve on average, so the ratio is undefined")
                   + f": **{status(ok)}**")
    else:
        out.append(f"- (a) KITTI estimated vs given depth improvement: **{status(None)}**")

    # (b) estimated poses: gamma Abs Diff and delta1 both better
    if ke:
        b1, a1 = mean_of(ke, "before", "gamma_abs_diff"), mean_of(ke, "after", "gamma_abs_diff")
        b2, a2 = mean_of(ke, "before", "gamma_delta1"), mean_of(ke, "after", "gamma_delta1")
        per_seed = sum(metric(r, "after", "gamma_abs_diff", "le80m") < metric(r, "before", "gamma_abs_diff", "le80m")
                       and metric(r, "after", "gamma_delta1", "le80m") > metric(r, "before", "gamma_delta1", "le80m")
                       for r in ke.values())
        ok = a1 < b1 and a2 > b2
        out.append(f"- (b) KITTI, estimated poses: gamma Abs Diff {b1:.4f} -> {a1:.4f}, gamma delta1 {b2:.3f} -> "
                   f"{a2:.3f} (both better in {per_seed} of {len(ke)} runs): **{status(ok)}**")
    else:
        out.append(f"- (b) KITTI estimated poses, gamma Abs Diff and delta1: **{status(None)}**")

    # (c) GfM <= 20 m gamma (estimated poses) vs the adapted depth-only + RANSAC baseline
    if ke and base:
        g = values(ke, "after", "gamma_abs_diff", "le20m")
        bl = values(base, "after", "gamma_abs_diff", "le20m")
        gm, bm = mean_std(g)[0], mean_std(bl)[0]
        ok = gm < bm
        out.append(f"- (c) KITTI <= 20 m gamma Abs Diff after adaptation: GfM (estimated poses) {pm(g, 4)} "
                   f"(n={len(ke)}) vs depth-only + RANSAC (given poses) {pm(bl, 4)} (n={len(base)})"
                   + (f", GfM {abs(100 * (bm - gm) / bm):.0f} % {'lower' if gm < bm else 'higher'}"
                      if bm > 0 and math.isfinite(gm) else "")
                   + f": **{status(ok)}**")
    else:
        out.append(f"- (c) GfM vs adapted depth-only + RANSAC baseline at <= 20 m: **{status(None)}**")

    # (d) learned poses do not diverge
    parts, bad, total = [], 0, 0
    for target in TARGETS:
        lg = runs.get(("gfm", target, "learned"), {})
        if not lg:
            continue
        worse = sum(r.get("ground_truth_verdict") == "worse" for r in lg.values())
        bad += worse
        total += len(lg)
        parts.append(f"{target}: gamma Abs Diff {mean_of(lg, 'before', 'gamma_abs_diff'):.4f} -> "
                     f"{mean_of(lg, 'after', 'gamma_abs_diff'):.4f}, depth Abs Rel "
                     f"{mean_of(lg, 'before', 'depth_abs_rel'):.3f} -> {mean_of(lg, 'after', 'depth_abs_rel'):.3f}, "
                     f"{worse} of {len(lg)} runs worse")
    out.append("- (d) learned poses do not diverge (no run's gamma Abs Diff or depth Abs Rel worse than the parent's "
               f"by more than {100 * NOISE:.0f} %): " + ("; ".join(parts) if parts else "no runs")
               + f": **{status(None if not total else bad == 0)}**")

    # (e) the gate against the ground truth, every GfM run
    acc_b = n_b = rej_w = n_w = n_u = acc_u = 0
    wrong = []
    for (kind, target, mode), group in sorted(runs.items()):
        if kind != "gfm":
            continue
        for seed, r in sorted(group.items()):
            if r.get("gate") is None:
                continue
            passed, truth = bool(r["gate"]["passed"]), r.get("ground_truth_verdict")
            if truth == "better":
                n_b += 1
                acc_b += passed
                if not passed:
                    wrong.append(f"{target}/{mode}/seed{seed} improved but was rejected")
            elif truth == "worse":
                n_w += 1
                rej_w += not passed
                if passed:
                    wrong.append(f"{target}/{mode}/seed{seed} got worse but was accepted")
            else:
                n_u += 1
                acc_u += passed
    n_all = n_b + n_w + n_u
    out.append(f"- (e) the gate against the ground truth (GfM runs: {n_all}): accepted {acc_b} of {n_b} runs that "
               f"improved, rejected {rej_w} of {n_w} runs that got worse; {n_u} runs unchanged within "
               f"{100 * NOISE:.0f} % ({acc_u} of them accepted, not counted)"
               + (f"; misjudged: {'; '.join(wrong)}" if wrong else "")
               + ("; no run got worse, so these runs do not test the rejection half" if n_all and not n_w else "")
               + f": **{status(None if not n_all else acc_b == n_b and rej_w == n_w)}**")
    out += [""] + gate_settings_note(runs)
    out += ["Ground-truth verdict per run (`adaptation_benchmark.verdict`): *better* when gamma Abs Diff and "
            f"depth Abs Rel (80 m) both fall by more than {100 * NOISE:.0f} %, *worse* when either rises by "
            f"more than {100 * NOISE:.0f} %, else *unchanged*.", ""]
    return out


def current_gate() -> object | None:
    """The library's current default ``GateConfig`` (None if it cannot be imported)."""
    try:
        from adaptation.gate import GateConfig
    except Exception:  # noqa: BLE001 - the report still works from the JSON alone
        return None
    return GateConfig()


def redecide(run: dict, cfg: object) -> tuple[bool, list[str]] | None:
    """The run's gate decision under ``cfg``'s thresholds, from the recorded values (the
    measured numbers do not depend on the thresholds), and the checks whose threshold
    differs from the recorded one. None when the run has no gate."""
    gate = run.get("gate")
    if not gate:
        return None
    met = gate.get("metrics") or {}
    rules = {
        "photometric": (cfg.margin, lambda v, t: v > t),
        "normal": (cfg.max_normal_deg, lambda v, t: v <= t),
        "plane_height": (cfg.height_tolerance, lambda v, t: abs(v - 1.0) <= t),
        "plane_normal": (cfg.plane_normal_tolerance_deg, lambda v, t: v <= t),
        "road_gamma_flat": (cfg.max_road_gamma_gradient, lambda v, t: v <= t),
        "canary_gamma": (num(met.get("parent_canary_gamma_abs_diff")) * (1 + cfg.canary_margin)
                         + cfg.canary_gamma_floor, lambda v, t: v <= t),
        "canary_depth": (num(met.get("parent_canary_depth_abs_rel")) * (1 + cfg.canary_depth_margin)
                         + cfg.canary_depth_floor, lambda v, t: v <= t),
    }
    passed, changed = True, []
    for c in gate["checks"]:
        ok = bool(c["passed"])
        if c["name"] in rules and c.get("value") is not None and c.get("threshold") is not None:
            thr, rule = rules[c["name"]]
            if math.isfinite(thr) and abs(thr - num(c["threshold"])) > 1e-9 * max(1.0, abs(thr)):
                changed.append(c["name"])
                v = num(c["value"])
                ok = math.isfinite(v) and rule(v, thr)
        passed = passed and ok
    return passed, changed


def gate_settings_note(runs: Runs) -> list[str]:
    """Runs gated with thresholds other than the current GateConfig: which, and whether
    their decision would change under the current thresholds."""
    cfg = current_gate()
    if cfg is None:
        return []
    stale, flips = [], []
    for (kind, target, mode), group in sorted(runs.items()):
        for seed, r in sorted(group.items()):
            out = redecide(r, cfg) if kind == "gfm" else None
            if out is None or not out[1]:
                continue
            stale.append(f"{target}/{mode}/seed{seed} ({', '.join(out[1])})")
            if out[0] != bool(r["gate"]["passed"]):
                flips.append(f"{target}/{mode}/seed{seed} would be {'accepted' if out[0] else 'rejected'}")
    if not stale:
        return []
    return [f"Gate settings: {len(stale)} runs were gated with thresholds other than the current "
            f"`GateConfig` defaults (canary margins {cfg.canary_margin:g} / {cfg.canary_depth_margin:g}); the runs "
            f"and the checks concerned: {'; '.join(stale)}. The report counts their recorded decisions."
            " Re-deciding them from their recorded values under the current thresholds "
            + (f"changes: {'; '.join(flips)}." if flips else "changes none of the decisions."), ""]


def first_seed(group: dict[int, dict]) -> tuple[int, dict] | None:
    return min(group.items()) if group else None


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
    v = num(x)
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    return f"{v:.4g}" if math.isfinite(v) else str(x)


def kitti_normals_section(runs: Runs) -> list[str]:
    picks = [(mode, first_seed(runs.get(("gfm", "kitti", mode), {}))) for mode in MODES]
    picks = [(m, p) for m, p in picks if p is not None]
    if not picks:
        return []
    before = picks[0][1][1]["before"].get("frame_normal_errors_deg") or []
    frames = int(num(picks[0][1][1]["before"].get("frames")) or 0)
    cols = [("before (parent)", before)] + [(f"{m} (seed {s}), after", r["after"].get("frame_normal_errors_deg") or [])
                                            for m, (s, r) in picks]
    n = max(len(c) for _, c in cols)
    label = (lambda i: f"{41 + i:06d}") if n == frames == 10 else (lambda i: f"#{i + 1}")
    out = ["### KITTI: road normal per evaluated frame", "",
           "Angle (deg) between the predicted road normal and the normal of the RANSAC plane fitted to the "
           "frame's LiDAR road points, frames 41-50 of odometry 04. " + KITTI_NOTE, "",
           "| frame | " + " | ".join(c for c, _ in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for i in range(n):
        out.append(f"| {label(i)} | " + " | ".join(number(num(c[i]), 2) if i < len(c) else "n/a" for _, c in cols) + " |")
    out.append("| mean | " + " | ".join(number(mean_std([num(x) for x in c])[0], 2) for _, c in cols) + " |")
    return out + [""]


def poses_section(poses: dict) -> list[str]:
    size = poses.get("size") or ["?", "?"]
    out = ["## Pose estimation", "",
           f"`python benchmarks/pose_benchmark.py` (`adaptation.pose_estimation`, {size[0]}x{size[1]}, "
           f"{poses.get('frames')} frames per synthetic clip, seeds {', '.join(map(str, poses.get('seeds') or []))}; "
           "KITTI 04: all its frames). "
           "Errors are median (p90) over the pairs that pass the quality test. Road normal: against the "
           "synthetic world's exact normal, on KITTI against a RANSAC plane fitted to the frame's LiDAR road "
           "points. Step error: the chained trajectory's relative step-length error over all pairs. "
           + KITTI_NOTE, "",
           "| set | pairs ok / all | dropped (reason) | rotation (deg) | translation direction (deg) | "
           "scale error | road normal (deg) | step error | s per pair |", "|---" * 9 + "|"]

    def mp(d: dict | None, digits: int) -> str:
        d = d or {}
        return f"{number(num(d.get('median')), digits)} ({number(num(d.get('p90')), digits)})"

    for name, s in poses.get("sets", {}).items():
        a = s.get("aggregate", {})
        why = ", ".join(f"{k} {v}" for k, v in sorted((a.get("dropped_reasons") or {}).items())) or "-"
        out.append(f"| {name} | {a.get('pairs_ok')} / {a.get('pairs')} | {why} | {mp(a.get('rotation_deg'), 3)} | "
                   f"{mp(a.get('translation_dir_deg'), 2)} | {mp(a.get('scale_error'), 3)} | "
                   f"{mp(a.get('normal_deg'), 2)} | {mp(a.get('step_error'), 3)} | "
                   f"{number(num(a.get('seconds_per_pair')), 2)} |")
    out.append("")
    for name, s in poses.get("sets", {}).items():
        for run in s.get("runs") or []:
            sanity = run.get("sanity")
            if not sanity:
                continue
            gtp, lid = sanity.get("gt_pose_road_height_m") or {}, sanity.get("lidar_plane_height_m") or {}
            out += [f"Sanity ({name}): stated camera height {number(num(sanity.get('stated_camera_height_m')), 2)} m; "
                    f"the road plane that the ground-truth poses imply sits at {number(num(gtp.get('median')), 3)} m "
                    f"(p10-p90 {number(num(gtp.get('p10')), 2)}-{number(num(gtp.get('p90')), 2)}), the LiDAR road "
                    f"plane at {number(num(lid.get('median')), 3)} m (p10-p90 {number(num(lid.get('p10')), 2)}-"
                    f"{number(num(lid.get('p90')), 2)}).", ""]
    return out


CLIENTS = {"infer": "inference", "frames": "frame stream", "clips": "clip upload"}


def load_faults_section(lf: dict) -> list[str]:
    rss = lf.get("peak_rss_mb") or {}
    ack, lost = lf.get("acknowledged") or {}, lf.get("lost") or {}
    clients = lf.get("clients") or {}
    out = ["## Load and faults (service)", "",
           f"`python benchmarks/bench_load_faults.py --seconds {lf.get('seconds', 0):.0f}` (loopback only; results in "
           "`benchmarks/results/load_faults.json`; 2-core CPU machine, 128x64 model input). "
           f"{sum(clients.values())} clients ({', '.join(f'{v} {CLIENTS.get(k, k)}' for k, v in clients.items())}) "
           "spread over "
           "every live server while: " + "; ".join(lf.get("events") or []) + ".", "",
           "| requests | 2xx | 4xx | 5xx | connection errors | acknowledged frames / clips | lost frames / clips | "
           "peak RSS (MB) |", "|---" * 8 + "|",
           f"| {lf.get('requests', 0):,} | {lf.get('2xx', 0):,} | {lf.get('4xx', 0):,} | {lf.get('5xx', 0):,} | "
           f"{lf.get('connection_errors', 0)} | {ack.get('frames')} / {ack.get('clips')} | "
           f"{lost.get('frames')} / {lost.get('clips')} | "
           + ", ".join(f"{k} {v:.0f}" for k, v in rss.items()) + " |", "",
           "Job states seen: " + "; ".join(f"{k}: `{v}`" for k, v in (lf.get("jobs") or {}).items()) + ".",
           "Connection errors are requests sent to a server in the instant it was killed, before the clients "
           "dropped it. The run shows no more than it measured: one machine, one data dir, "
           f"{lf.get('seconds', 0):.0f} s.", ""]
    return out


# ---------------------------------------------------------------- plots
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


def adaptation_section(runs: Runs) -> list[str]:
    present = sum(len(g) for g in runs.values())
    expected = (len(TARGETS) * len(MODES) + 1) * len(SEEDS)
    out = ["## Adaptation, pose modes side by side", "",
           "Each run (`--adapt-mode full`: every weight; the adapter runs are in the next section) adapts the "
           "shipped base `gfm-effnet-lite0` (320x96 input) for 100 steps through "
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
    modes_plot(runs, IMG / "adaptation-modes.png")
    kitti_loss_plot(runs, IMG / "adaptation-loss-kitti.png")
    out += ["![before/after by pose mode](img/adaptation-modes.png)", "",
            "![KITTI loss curves](img/adaptation-loss-kitti.png)", ""]
    out += goals_section(runs) + gate_section(runs) + kitti_normals_section(runs) + all_runs_section(runs)
    return out


def all_runs_section(runs: Runs) -> list[str]:
    out = ["### Every run", "",
           "80 m bin, before -> after. Gate: accepted / rejected (the depth-only baseline has none).", "",
           "| model | target | poses | seed | gamma Abs Diff | gamma delta1 | depth Abs Rel | normal (deg) | "
           "ground truth | gate | s |", "|---" * 11 + "|"]
    for (kind, target, mode), group in sorted(runs.items(), key=lambda kv: (kv[0][0] != "gfm", list(TARGETS).index(
            kv[0][1]) if kv[0][1] in TARGETS else 99, MODES.index(kv[0][2]))):
        for seed, r in sorted(group.items()):
            def ba(key: str, digits: int, bin_key: str | None = "le80m") -> str:
                return (f"{number(metric(r, 'before', key, bin_key), digits)} -> "
                        f"{number(metric(r, 'after', key, bin_key), digits)}")
            gate = r.get("gate")
            out.append(f"| {'GfM' if kind == 'gfm' else 'depth-only'} | {target} | {mode} | {seed} | "
                       f"{ba('gamma_abs_diff', 4)} | {ba('gamma_delta1', 3)} | {ba('depth_abs_rel', 3)} | "
                       f"{ba('normal_error_deg', 2, None)} | {r.get('ground_truth_verdict')} | "
                       f"{'-' if gate is None else 'accepted' if gate['passed'] else 'rejected'} | "
                       f"{number(num(r.get('adapt_wall_s')), 0)} |")
    return out + [""]


def base_section(base: dict) -> list[str]:
    held = set(base["held_out_domains"])
    names = list(base["models"])
    out = ["## Base weights side by side", "",
           "Overall (80 m cap) gamma Abs Diff / metric depth Abs Rel per domain (held-out domains marked *). "
           "Command: `python benchmarks/base_model_comparison.py <checkpoints>`.", "",
           "| domain | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    domains = next(iter(base["models"].values()))["synthetic"]
    for d in domains:
        cells = [f"{fmt(base['models'][n]['synthetic'][d]['le80m']['gamma_abs_diff'])} / "
                 f"{fmt(base['models'][n]['synthetic'][d]['le80m']['depth_abs_rel'])}" for n in names]
        out.append(f"| {d}{' *' if d in held else ''} | " + " | ".join(cells) + " |")
    if all("kitti" in base["models"][n] for n in names):
        cells = [f"{fmt(base['models'][n]['kitti']['le80m']['gamma_abs_diff'])} / "
                 f"{fmt(base['models'][n]['kitti']['le80m']['depth_abs_rel'])}" for n in names]
        out.append("| KITTI 04, frames 41-50 (LiDAR) | " + " | ".join(cells) + " |")
    return out + [""]


def resolution_section(res: dict) -> list[str]:
    """320x96 against 640x192 base weights on the same full-resolution ground truth."""
    held = set(res["held_out_domains"])
    models = res["models"]
    names = list(models)
    sizes = ", ".join(f"`{n}` runs at {'x'.join(map(str, models[n]['input_size']))}" for n in names)
    eval_size = "x".join(map(str, next(iter(models.values()))["eval_size"]))
    out = ["## Input size: 320x96 against 640x192", "",
           f"Every model scored on the same {eval_size} ground truth ({sizes}; maps brought to the ground "
           "truth's resolution). Gamma Abs Diff / depth Abs Rel at <= 20 m and overall (80 m), road-normal "
           "error in degrees; held-out domains marked *. Command: `python benchmarks/base_model_comparison.py "
           "<checkpoints> --eval-size 640x192 --out benchmarks/results/resolution.json`.", "",
           "| domain | " + " | ".join(f"{n}: <= 20 m | 80 m | normal" for n in names) + " |",
           "|---|" + "---|---|---|" * len(names)]

    def cells(entry: dict) -> str:
        return (f"{fmt(entry['le20m']['gamma_abs_diff'], 4)} / {fmt(entry['le20m']['depth_abs_rel'])} | "
                f"{fmt(entry['le80m']['gamma_abs_diff'], 4)} / {fmt(entry['le80m']['depth_abs_rel'])} | "
                f"{fmt(entry['normal_error_deg'], 2)}")

    for d in next(iter(models.values()))["synthetic"]:
        out.append(f"| {d}{' *' if d in held else ''} | " + " | ".join(cells(models[n]["synthetic"][d]) for n in names)
                   + " |")
    if all("kitti" in models[n] for n in names):
        out.append("| KITTI 04, frames 41-50 (LiDAR) | " + " | ".join(cells(models[n]["kitti"]) for n in names) + " |")
    return out + [""]


def speed_section(speed: dict, service: dict | None) -> list[str]:
    peak, after = speed["peak_gflops"], speed.get("peak_gflops_after", speed["peak_gflops"])
    load = speed.get("load_average_1_5_15", {})
    out = ["## Speed", "",
           f"{speed['threads']} threads of {speed['cpu_count']} cores, torch {speed['torch']}, ONNX Runtime "
           f"{speed.get('onnxruntime', '?')}. Peak measured in the same run (before / after the tables): matmul "
           f"{peak['matmul_1024']:.1f} / {after['matmul_1024']:.1f} GFLOP/s, 3x3 conv {peak['conv3x3_64ch']:.1f} / "
           f"{after['conv3x3_64ch']:.1f} GFLOP/s. Runtimes timed interleaved, {speed.get('rounds', '?')} rounds "
           f"(median, p10-p90); load average before / after: {load.get('before')} / {load.get('after')} (other "
           "work shared the cores). Gamma against torch eager: max abs difference on a random image (bar 1e-4), "
           "max and mean on a rendered kitti-like frame, and the max distance to the float64 forward on that frame "
           "(torch eager float32's own distance is given per model). *Matches*: random-image max <= 1e-4, frame "
           "distance to float64 <= 2x torch float32's, frame mean <= 1e-5. "
           "Command: `python benchmarks/speed_benchmark.py`.", "",
           "| model @ input | GFLOPs/frame | runtime | ms (median) | p10-p90 ms | fps | GFLOP/s | max d gamma, random | "
           "max d gamma, frame | mean d gamma, frame | max to float64, frame | matches |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, entry in speed["inference"].items():
        g = entry["gflops_per_frame"]
        for mode, m in entry["modes"].items():
            if "error" in m:
                out.append(f"| {key} | {g:.2f} | {mode} | failed: {m['error'][:60]} | | | | | | | | |")
                continue
            out.append(f"| {key} | {g:.2f} | {mode} | {m['ms']:.1f} | {m.get('p10_ms', m['ms']):.1f}-"
                       f"{m.get('p90_ms', m['ms']):.1f} | {m['fps']:.1f} | {g / (m['ms'] / 1e3):.0f} | "
                       f"{m['max_abs_gamma_diff_random']:.1e} | {m['max_abs_gamma_diff']:.1e} | "
                       f"{m['mean_abs_gamma_diff']:.1e} | {m['max_abs_gamma_diff_to_float64']:.1e} | "
                       f"{'yes' if m['matches_reference'] else 'no'} |")
        out.append(f"| {key} | | fastest matching: {entry['best_matching_mode']} | | | | "
                   f"{entry['achieved_gflops_best']:.0f} | | | | "
                   f"torch float32: {entry['eager_max_abs_gamma_diff_to_float64']:.1e} | |")
    out += ["", "`onnxruntime_batch4`: per frame of a batch of 4 (what micro-batching can gain). "
            "`onnxruntime_int8_encoder`: `benchmarks/onnx_int8.py` (static QDQ, encoder convolutions only).", "",
            "| adaptation step | size | batch | s/step (median) | p10-p90 s | triplets/s |", "|---|---|---|---|---|---|"]
    for a in speed["adaptation"]:
        out.append(f"| {a['variant']} | {a['size']} | {a['batch_size']} | {a['s_per_step']:.2f} | "
                   f"{a.get('p10_s', a['s_per_step']):.2f}-{a.get('p90_s', a['s_per_step']):.2f} | "
                   f"{a['triplets_per_s']:.2f} |")
    out += ["", f"Peak resident memory of the speed benchmark: {speed['peak_rss_mb']:.0f} MB.", ""]
    if service:
        out += service_section(service)
    return out


def service_section(service: dict) -> list[str]:
    configs = service["configs"]
    default = configs["no_batching"]
    out = ["### Through the service", "", f"Setup: {json.dumps(service['setup'])}", "",
           "| path | p50 ms | p95 ms |", "|---|---|---|"]
    for name, s in service["forward"].items():
        out.append(f"| bare forward, {name} | {s['p50_ms']:.1f} | {s['p95_ms']:.1f} |")
    for k in ("http_json", "http_npz", "http_json_during_adaptation"):
        out.append(f"| {k} | {default[k]['p50_ms']:.1f} | {default[k]['p95_ms']:.1f} |")
    out += ["", "Concurrent clients (closed loop, .npz responses), requests per second and latency:", "",
            "| configuration | adaptation job | clients | requests/s | p50 ms | p95 ms | requests |",
            "|---|---|---|---|---|---|---|"]
    for cname, c in configs.items():
        for phase, label in (("concurrency_idle", "no"), ("concurrency_adapting", "running")):
            for row in c[phase]:
                out.append(f"| {cname} | {label} | {row['clients']} | {row['requests_per_s']:.2f} | "
                           f"{row['p50_ms']:.0f} | {row['p95_ms']:.0f} | {row['requests']} |")
    out += ["", "Throughput at 16 clients over 1 client (goal >= 1.5x):", ""]
    for cname, c in configs.items():
        for phase, label in (("concurrency_idle", "idle"), ("concurrency_adapting", "adaptation running")):
            rows = {r["clients"]: r["requests_per_s"] for r in c[phase]}
            out.append(f"- {cname}, {label}: {rows[16] / rows[1]:.2f}x")
    out += ["", "Camera stream, `POST /v1/cameras/{id}/frames` with `infer=true` scheduled at 10 fps "
            "(up to 4 uploads in flight):", "",
            "| configuration | adaptation job | frames | achieved fps | p50 ms | p95 ms | max lag s | keeps up |",
            "|---|---|---|---|---|---|---|---|"]
    for cname, c in configs.items():
        for phase, label in (("stream_idle", "no"), ("stream_adapting", "running")):
            st = c[phase]
            out.append(f"| {cname} | {label} | {st['frames']} | {st['achieved_fps']} | {st['latency']['p50_ms']:.0f} | "
                       f"{st['latency']['p95_ms']:.0f} | {st['max_lag_s']} | {'yes' if st['keeps_up'] else 'no'} |")
    return out + [""]


def scale_section(scale: dict) -> list[str]:
    """Jobs per hour per Ray slot count and inference requests/s per replica count (benchmarks/scale.py)."""
    lines = ["## Scale-out: Ray slots and API replicas", "",
             f"`python benchmarks/scale.py` (`benchmarks/results/scale.json`): PostgreSQL + moto S3 + a local Ray "
             f"head on {scale.get('machine', 'this machine')}, model input {scale.get('model_input')}, batch "
             f"{scale.get('batch_size')}; one run, both halves of each ratio in it. Discussion and the capacity "
             "model: `docs/SCALING.md`.", "",
             "| Ray slots | jobs | steps each | wall (s) | jobs / hour | steps/s per job (min-max) | states |",
             "|---|---|---|---|---|---|---|"]
    for j in scale.get("jobs", []):
        sps = j.get("steps_per_s_per_job") or []
        spread = f"{min(sps):.2f}-{max(sps):.2f}" if sps else "n/a"
        states = ", ".join(f"{n} {k}" for k, n in Counter(j.get("states", [])).items())
        lines.append(f"| {j['slots']} | {j['jobs']} | {j['steps']} | {fmt(j['wall_s'], 1)} | {fmt(j['jobs_per_hour'], 1)} "
                     f"| {spread} | {states} |")
    lines += ["", "| API replicas | requests | concurrency | wall (s) | requests/s | ok |", "|---|---|---|---|---|---|"]
    for r in scale.get("inference", []):
        lines.append(f"| {r['replicas']} | {r['requests']} | {r['concurrency']} | {fmt(r['wall_s'], 2)} "
                     f"| {fmt(r['requests_per_s'], 2)} | {r['ok']} |")
    speeds = [statistics.median(r["steps_per_s_per_job"]) for r in scale.get("jobs", [])]
    per_job = (f" (median steps/s per job {' -> '.join(fmt(v, 2) for v in speeds)})" if len(speeds) == 2 else "")
    lines += ["", f"Ratios, 2 over 1: jobs per hour {fmt(scale.get('jobs_ratio_2_over_1'), 2)}, inference "
              f"{fmt(scale.get('infer_ratio_2_over_1'), 2)}. Both halves share the same 2 cores with PostgreSQL, "
              f"moto, the Ray head and the API replicas, so a second slot or replica splits those cores instead of "
              f"adding any{per_job}; the ratio that matters needs free cores or more nodes.", ""]
    return lines


def main() -> None:
    lines = ["# Benchmarks", "",
             "Generated by `python benchmarks/write_report.py` from `benchmarks/results/`; "
             "run everything with `bash benchmarks/run_all.sh`. Machine: the project's 2-core CPU box, no GPU.",
             ""]
    findings = DOCS / "BENCHMARKS_FINDINGS.md"
    if findings.exists():
        lines += [findings.read_text()]
    base = merged_base_models()
    speed, service = load("speed"), load("service_latency")
    poses, load_faults = load("poses"), load("load_faults")
    runs = load_runs()
    if base:
        lines += base_section(base)
    resolution = load("resolution")
    if resolution:
        lines += resolution_section(resolution)
    if runs:
        lines += adaptation_section(runs)
    lines += adapter_section() + clip_section(load("clip_to_version")) + fleet_section(load("fleet"))
    if poses:
        lines += poses_section(poses)
    if speed:
        lines += speed_section(speed, service)
    if load_faults:
        lines += load_faults_section(load_faults)
    lines += soak_section(load("soak"))
    scale = load("scale")
    if scale:
        lines += scale_section(scale)
    limits = DOCS / "BENCHMARKS_LIMITS.md"
    if limits.exists():
        lines += [limits.read_text()]
    (DOCS / "BENCHMARKS.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {DOCS / 'BENCHMARKS.md'}")


if __name__ == "__main__":
    main()
