"""The section "Speed" (``speed.json``): each model and runtime against torch eager, the
adaptation step, and the service's latency beneath it."""

from __future__ import annotations

from .service import service_section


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
