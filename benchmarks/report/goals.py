"""The adaptation goals of issue 8, each checked here with the numbers it was decided on; a goal
on missing runs is n/a, never PASS."""

from __future__ import annotations

import math

from .gate_settings import gate_settings_note
from .numbers import mean_std, pm
from .runs import TARGETS, Runs, metric, values

NOISE = 0.02  # the benchmark's "unchanged" band (adaptation_benchmark.NOISE)


def mean_of(group: dict[int, dict], phase: str, key: str, bin_key: str | None = "le80m") -> float:
    """The mean over seeds that a goal is decided on (80 m bin unless stated)."""
    return mean_std(values(group, phase, key, bin_key))[0]


def status(ok: bool | None) -> str:
    """A goal's verdict; None (runs missing) is never PASS."""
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
