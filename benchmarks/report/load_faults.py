"""The section "Load and faults" (``load_faults.json``, ``bench_load_faults.py``)."""

from __future__ import annotations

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
