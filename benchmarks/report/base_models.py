"""The base weights compared (``base_models*.json``, ``resolution.json``, both from
``base_model_comparison.py``): per domain, and 320x96 against 640x192 input."""

from __future__ import annotations

from .numbers import fmt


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
