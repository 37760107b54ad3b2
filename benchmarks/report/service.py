"""The subsection "Through the service" (``service_latency.json``): HTTP latency, concurrent
clients and camera streams per serving configuration."""

from __future__ import annotations

import json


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
