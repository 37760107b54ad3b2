"""The section "Scale-out" (``scale.json``, ``benchmarks/scale.py``)."""

from __future__ import annotations

import statistics
from collections import Counter

from .numbers import fmt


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
