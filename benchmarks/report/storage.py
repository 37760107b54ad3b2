"""The storage section of docs/BENCHMARKS.md (issue 20): the soak
of the embedded default (``soak.json``, ``benchmarks/soak.py``)."""

from __future__ import annotations


def soak_section(soak: dict | None) -> list[str]:
    if not soak:
        return []
    samples = soak["samples"]
    half = soak["second_half"]
    s = soak["settings"]
    lines = ["## Storage under a soak: does the data dir stay flat?", "",
             f"`python benchmarks/soak.py --minutes {soak['minutes']:g} --seed {soak['seed']}`: the real server on its "
             f"embedded default (SQLite, local blobs, the local worker; {soak['image']} frames), "
             f"{soak['minutes']:g} minutes of mixed load at once: two cameras each posting a new frame every 0.25 s "
             "(one with online adaptation every 48 frames), a 12-frame clip with `adapt=true` (5 steps) every "
             "45 s, and one client inferring back to back. Retention is short so that it shows within minutes: "
             f"buffer {s['GFM_STREAM_BUFFER_SIZE']} frames, the newest {s['GFM_RETAIN_CANDIDATES']} unpromoted "
             "versions per camera, rejected versions and clips 90 s, blobs 30 s after their last use, a sweep every "
             f"{s['GFM_BLOB_SWEEP_INTERVAL_S']} s. One run (seed {soak['seed']}); the data dir is sampled every 10 s.",
             "", "![data dir size over the soak](img/soak.png)", "",
             "| minute | data dir (MB) | of which SQLite / ONNX (MB) | posted so far (MB) | frames (blobs, MB) "
             "| clips (rows, MB) | versions (rows, MB) |",
             "|---|---|---|---|---|---|---|"]
    step = max(1, len(samples) // 10)
    for x in samples[::step] + ([samples[-1]] if (len(samples) - 1) % step else []):
        st = x["storage"]
        parts = x.get("parts", {})
        lines.append(f"| {x['t_s'] / 60:.1f} | {x['data_dir_bytes'] / 1e6:.1f} "
                     f"| {parts.get('sqlite', 0) / 1e6:.1f} / {parts.get('onnx', 0) / 1e6:.1f} | {x['posted_bytes'] / 1e6:.1f} "
                     f"| {st['frames']['blobs']}, {st['frames']['bytes'] / 1e6:.1f} "
                     f"| {st['clips']['rows']}, {st['clips']['bytes'] / 1e6:.1f} "
                     f"| {st['versions']['rows']}, {st['versions']['bytes'] / 1e6:.1f} |")
    jobs = ", ".join(f"{n} {state}" for state, n in sorted(soak["jobs"].items()))
    errors = ", ".join(f"{n} x {what}" for what, n in sorted(soak["errors"].items())) or "none"
    lines += ["", f"Second half of the run: the data dir between {half['min_bytes'] / 1e6:.1f} and "
              f"{half['max_bytes'] / 1e6:.1f} MB, a least-squares slope of {half['data_dir_slope_bytes_per_min'] / 1e6:+.2f} "
              f"MB/min while the load posted {half['posted_bytes_per_min'] / 1e6:.2f} MB/min. Requests: "
              + ", ".join(f"{n} {what}" for what, n in sorted(soak["counts"].items()))
              + f"; refused: {errors}. Jobs: {jobs}; versions left at the end: {soak['versions_left']}. The server's "
              "log (this script writes it into the data dir; a deployment sends it to stderr) is left out of the "
              "data dir's size.", ""]
    failed = soak.get("job_errors") or {}
    if failed:
        lines += ["Why the failed jobs failed (first 90 characters of `error`):", ""]
        lines += [f"- {n} x `{e}`" for e, n in sorted(failed.items(), key=lambda kv: -kv[1])] + [""]
    return lines
