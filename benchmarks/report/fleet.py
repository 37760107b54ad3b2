"""The fleet sections of docs/BENCHMARKS.md (issue 19):
adapter against full adaptation (``adaptation/*-adapter-lr*.json`` against the full runs),
serving many cameras (``fleet.json``) and clip upload to gated version (``clip_to_version.json``)."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

from benchmarks_common import RESULTS

ADAPTER_RUN = re.compile(r"^gfm-(.+)-(given|estimated|learned)-adapter-lr([0-9.]+)-seed(\d+)\.json$")
FULL_RUN = re.compile(r"^gfm-(.+)-(given|estimated|learned)-seed(\d+)\.json$")
TOLERANCE = 0.05
"""The goal: adapter adaptation within 5 % of full fine-tuning (or better)."""


def _mean_sd(values: list[float], digits: int) -> str:
    vals = [v for v in values if v == v]
    if not vals:
        return "n/a"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f} (1 run)"
    return f"{statistics.mean(vals):.{digits}f} ± {statistics.stdev(vals):.{digits}f}"


def _after(run: dict, key: str) -> float:
    return float(run["after"]["le80m"][key])


def _canary(run: dict, key: str) -> float:
    metrics = (run.get("gate") or {}).get("metrics") or {}
    value = metrics.get(f"candidate_canary_{key}")
    return float("nan") if value is None else float(value)


def _groups(directory: Path) -> dict[tuple[str, str, str], list[dict]]:
    """(target, poses, 'full' | 'adapter xN') -> runs."""
    out: dict[tuple[str, str, str], list[dict]] = {}
    for path in sorted(directory.glob("gfm-*.json")):
        run = json.loads(path.read_text())
        adapter = ADAPTER_RUN.match(path.name)
        full = FULL_RUN.match(path.name)
        if adapter:
            out.setdefault((adapter[1], adapter[2], f"adapter (lr x{adapter[3]})"), []).append(run)
        elif full:
            out.setdefault((full[1], full[2], "full"), []).append(run)
    return out


def adapter_section(directory: Path = RESULTS / "adaptation") -> list[str]:
    groups = _groups(directory)
    adapters = sorted({k for k in groups if k[2] != "full"})
    if not adapters:
        return []
    out = ["## Adapter or full adaptation", "",
           "The same runs as above (`benchmarks/adaptation_benchmark.py`, 100 steps, seeds 0-2, one thread each), "
           "training only the adapter (`--adapt-mode adapter`, the default: `models.adapters`, a rank-32 update of "
           "the decoder's two deepest convolutions, the conv biases and the normal head's output layer, 0.87 MB) "
           "against every weight (`--adapt-mode full`, the runs of the tables above; their step time and memory "
           "were not recorded then). Canary: gamma Abs Diff and depth Abs Rel on the shipped synthetic canary "
           "frames after adaptation (forgetting; the base scores 0.0132 and 0.136). After: the 80 m bin on frames "
           "never adapted on.", "",
           "| target | poses | trains | runs | depth Abs Rel after | gamma Abs Diff after | canary gamma | "
           "canary depth | s / step | peak RSS (MB) | version (bytes) | gate accepted |", "|---" * 12 + "|"]
    for target, poses, mode in sorted({(t, p, m) for (t, p, m) in groups if (t, p) in {(a, b) for a, b, _ in adapters}}):
        runs = groups[(target, poses, mode)]
        step = [float(r["step_s"]) for r in runs if "step_s" in r] or [r["adapt_wall_s"] / r["steps"] for r in runs]
        rss = [float(r["peak_rss_mb"]) for r in runs if "peak_rss_mb" in r]
        size = [float(r["version_bytes"]) for r in runs if "version_bytes" in r]
        out.append(f"| {target} | {poses} | {mode} | {len(runs)} | "
                   f"{_mean_sd([_after(r, 'depth_abs_rel') for r in runs], 3)} | "
                   f"{_mean_sd([_after(r, 'gamma_abs_diff') for r in runs], 4)} | "
                   f"{_mean_sd([_canary(r, 'gamma_abs_diff') for r in runs], 4)} | "
                   f"{_mean_sd([_canary(r, 'depth_abs_rel') for r in runs], 3)} | {_mean_sd(step, 2)} | "
                   f"{_mean_sd(rss, 0) if rss else 'n/a'} | {int(max(size)) if size else 21_800_000} | "
                   f"{sum(bool(r['gate'] and r['gate']['passed']) for r in runs)} of {len(runs)} |")
    out += ["", *goal_lines(groups, adapters), ""]
    return out


def goal_lines(groups: dict[tuple[str, str, str], list[dict]], adapters: list[tuple[str, str, str]]) -> list[str]:
    """The issue's goal on KITTI, checked on the means over seeds."""
    lines = ["Goal: on KITTI 04, adapter depth Abs Rel and gamma Abs Diff within 5 % of full fine-tuning or better, "
             "with lower canary drift:", ""]
    for target, poses, mode in adapters:
        full = groups.get((target, poses, "full"))
        if target != "kitti" or not full:
            continue
        ada = groups[(target, poses, mode)]
        checks = []
        for key, label in (("depth_abs_rel", "depth"), ("gamma_abs_diff", "gamma")):
            a = statistics.mean(_after(r, key) for r in ada)
            f = statistics.mean(_after(r, key) for r in full)
            checks.append(f"{label} {a:.4f} vs {f:.4f} ({(a - f) / f:+.1%}: "
                          f"{'met' if a <= f * (1 + TOLERANCE) else 'NOT met'})")
        ca = statistics.mean(_canary(r, "depth_abs_rel") for r in ada)
        cf = statistics.mean(_canary(r, "depth_abs_rel") for r in full)
        checks.append(f"canary depth {ca:.3f} vs {cf:.3f} ({'lower' if ca < cf else 'NOT lower'})")
        lines.append(f"- {poses} poses, {mode}, {len(ada)} vs {len(full)} runs: " + "; ".join(checks))
    return lines


def fleet_section(fleet: dict | None) -> list[str]:
    if not fleet:
        return []
    u, b = fleet["unbatched"], fleet.get("batched", {})
    args = fleet["args"]

    def row(name: str, phase: dict, note: str) -> str:
        return (f"| {name} | {phase['p50_ms']['mean']:.1f} ({phase['p50_ms']['min']:.1f}-{phase['p50_ms']['max']:.1f}) | "
                f"{phase['p95_ms']['mean']:.1f} | {phase['requests_per_s']['mean']:.2f} "
                f"({phase['requests_per_s']['min']:.2f}-{phase['requests_per_s']['max']:.2f}) | {note} |")

    solo = u["one_camera_adapter"]
    rr = u["round_robin"]
    out = ["## A fleet on one service", "",
           f"`python benchmarks/fleet.py --cameras {args['cameras']} --registered {args['registered']} --seconds "
           f"{args['seconds']} --repeats {args['repeats']}`: one real server (embedded defaults, 640x192 PNG frames, "
           "served at 320x96), cameras registered through the API, each with its own adapter version in production "
           "(the base with every adapter tensor moved), closed-loop clients on the same 2 cores; mean (min-max) of "
           f"{args['repeats']} runs of {args['seconds']} s.", "",
           "| requests | p50 ms | p95 ms | req/s | |", "|---|---|---|---|---|",
           row("one camera, base version (ONNX Runtime)", u["one_camera_base"], "what one camera without adapters costs"),
           row("one camera, its adapter version", solo, "on the base's adapter graph (ONNX Runtime)"),
           row(f"{args['cameras']} cameras round-robin (1 client)", rr, f"after one warm pass ({u['first_pass']['seconds']} s "
               f"for {u['first_pass']['cameras']} first requests)")]
    if "registered" in u:
        out.append(row(f"{u['registered']['cameras']} cameras, requests spread over all", u["registered"],
                       "more adapters than the cache holds: misses included"))
    if b:
        out.append(row(f"{args['cameras']} cameras round-robin, {b['clients']} clients, micro-batching", b["round_robin"],
                       "one forward mixes cameras"))
    p50 = rr["p50_ms"]["mean"] / solo["p50_ms"]["mean"]
    tput = rr["requests_per_s"]["mean"] / solo["requests_per_s"]["mean"]
    rss_delta = u["rss_round_robin_mb"] - u["rss_one_adapter_mb"]
    out += ["", f"Server RSS: {u['rss_idle_mb']} MB idle, {u['rss_one_adapter_mb']} MB serving one camera, "
            f"{u['rss_round_robin_mb']} MB serving {args['cameras']}"
            + (f", {u['rss_registered_mb']} MB after {u['registered']['cameras']}" if "registered" in u else "") + ". "
            f"Adapter version {u['adapter_bytes']['max']:,} bytes against {u['base_bytes']:,} for the base file "
            "(21.8 MB for a float32 full version).", "",
            f"Goals ({args['cameras']} cameras against one camera on its adapter, same run): p50 {p50:.2f}x "
            f"({'met' if p50 <= 1.25 else 'NOT met'}: <= 1.25x), throughput {tput:.2f}x "
            f"({'met' if tput >= 0.8 else 'NOT met'}: >= 0.8x), RSS +{rss_delta:.0f} MB "
            f"({'met' if rss_delta <= 1024 else 'NOT met'}: <= +1 GB). Against one camera on the base version "
            f"(no adapter): p50 {rr['p50_ms']['mean'] / u['one_camera_base']['p50_ms']['mean']:.2f}x, throughput "
            f"{rr['requests_per_s']['mean'] / u['one_camera_base']['requests_per_s']['mean']:.2f}x. Cache counters after the run: "
            f"`{'`, `'.join(u['metrics'])}`.", ""]
    return out


def clip_section(clip: dict | None) -> list[str]:
    if not clip:
        return []
    out = ["## From clip upload to gated version", "",
           f"`python benchmarks/clip_to_version.py`: {clip['setup']}", "",
           "| adapt mode | upload (s) | queued -> first step (s): decode, poses | training (s) | gate, registration (s) | "
           "total (s) | s / step | state | version bytes |", "|---" * 9 + "|"]
    for r in clip["runs"]:
        out.append(f"| {r['adapt_mode']} | {r['upload_s']:.1f} | {r['to_first_step_s']:.1f} | {r['training_s']:.1f} | "
                   f"{r['after_training_s']:.1f} | {r['total_s']:.1f} | {r['step_s']:.2f} | {r['state']} | "
                   f"{r['version_bytes']} |")
    return out + ["", "Goal: a 40-frame 1242x375 clip, 200 steps, upload to gated version <= 90 s on 2 cores.", ""]
