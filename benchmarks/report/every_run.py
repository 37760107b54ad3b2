"""Every adaptation run on one row, so that a mean's single seeds can be checked."""

from __future__ import annotations

from .numbers import num, number
from .runs import MODES, TARGETS, Runs, metric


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
