"""Runs gated under older ``GateConfig`` thresholds: which, and whether the current thresholds
would decide them otherwise, so that a changed default cannot pass unnoticed."""

from __future__ import annotations

import math

from .numbers import num
from .runs import Runs


def current_gate() -> object | None:
    """The library's current default ``GateConfig`` (None if it cannot be imported)."""
    try:
        from adaptation.gate import GateConfig
    except Exception:  # noqa: BLE001 - the report still works from the JSON alone
        return None
    return GateConfig()


def _parent(met: dict, key: str) -> float | None:
    value = met.get(key)
    return None if value is None else num(value)


def redecide(run: dict, cfg: object) -> tuple[bool, list[str]] | None:
    """The run's gate decision under ``cfg``'s thresholds, from the recorded values (the
    measured numbers do not depend on the thresholds), and the checks whose threshold
    differs from the recorded one. None when the run has no gate."""
    from adaptation.gate import no_worse_than, plane_height_allowed  # the gate's own limits

    gate = run.get("gate")
    if not gate:
        return None
    met = gate.get("metrics") or {}
    rules = {
        "photometric": (cfg.margin, lambda v, t: v > t),
        "normal": (cfg.max_normal_deg, lambda v, t: v <= t),
        "plane_height": (plane_height_allowed(cfg, _parent(met, "parent_plane_height_ratio")),
                         lambda v, t: abs(v - 1.0) <= t),
        "plane_normal": (no_worse_than(cfg.plane_normal_tolerance_deg, _parent(met, "parent_plane_normal_deg")),
                         lambda v, t: v <= t),
        "road_gamma_flat": (no_worse_than(cfg.max_road_gamma_gradient, _parent(met, "parent_road_gamma_gradient")),
                            lambda v, t: v <= t),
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
