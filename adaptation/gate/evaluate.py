"""The gate's decision: every check of a candidate against its parent (:func:`evaluate_gate`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from adaptation.batch import TripletBatch
from adaptation.gate.canary import Canary, canary_scores
from adaptation.gate.config import GateConfig
from adaptation.gate.photometric_score import common_mask_errors, mask_fraction
from adaptation.gate.road_geometry import RoadGeometry, road_geometry
from adaptation.losses import LossConfig, PathError
from adaptation.step import photometric_maps
from models.checks import GeometryInputError
from models.config import input_size

__all__ = ["GateCheck", "GateResult", "evaluate_gate", "nonfinite_tensors"]


@dataclass(frozen=True)
class GateCheck:
    """One check: what was measured, against what, and whether it passed.

    Attributes:
        name: one of :data:`CHECK_NAMES`.
        value: the candidate's number (None where it could not be measured).
        threshold: the limit it was held to (None where the check has none).
        passed: whether the check passed (a skipped check passes and says so in ``detail``).
        detail: one line for humans, with the parent's number where there is one.
    """

    name: str
    value: float | None
    threshold: float | None
    passed: bool
    detail: str

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "value": _json_float(self.value), "threshold": _json_float(self.threshold),
                "passed": self.passed, "detail": self.detail}


@dataclass(frozen=True)
class GateResult:
    """The gate's decision.

    Attributes:
        passed: every check passed.
        checks: every check, in :data:`CHECK_NAMES` order.
        reasons: the ``detail`` of each failed check, in the same order.
        metrics: parent and candidate numbers (``parent_*``, ``candidate_*``), counts.
    """

    passed: bool
    checks: tuple[GateCheck, ...]
    reasons: tuple[str, ...]
    metrics: dict[str, float | int | None] = field(default_factory=dict)

    def check(self, name: str) -> GateCheck:
        """The check called ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no gate check {name!r}; known: {[c.name for c in self.checks]}")

    @property
    def failed(self) -> tuple[str, ...]:
        """Names of the failed checks."""
        return tuple(c.name for c in self.checks if not c.passed)

    def as_dict(self) -> dict[str, object]:
        """JSON-safe dict: non-finite floats become None."""
        return {
            "passed": self.passed,
            "checks": [c.as_dict() for c in self.checks],
            "reasons": list(self.reasons),
            "metrics": {k: _json_float(v) for k, v in self.metrics.items()},
        }


def _json_float(v: object) -> object:
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def nonfinite_tensors(model: torch.nn.Module) -> list[str]:
    """Names of floating parameters and buffers that hold NaN or inf."""
    named = list(model.named_parameters()) + list(model.named_buffers())
    return [n for n, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())]


def _changed_tensors(candidate: torch.nn.Module, parent: torch.nn.Module) -> int:
    """How many state tensors differ (any key, shape, dtype or bit); every one if the keys differ."""
    if candidate is parent:
        return 0
    a, b = candidate.state_dict(), parent.state_dict()
    if a.keys() != b.keys():
        return max(len(a), len(b))
    changed = 0
    for k, t in a.items():
        u = b[k]
        if t.shape != u.shape or t.dtype != u.dtype or not torch.equal(t.detach().cpu(), u.detach().cpu()):
            changed += 1
    return changed


def _run(model: torch.nn.Module, fn):
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            return fn()
    finally:
        model.train(was_training)


@dataclass(frozen=True)
class _Score:
    maps: list[PathError] | None  # the photometric error maps per scale; None: not computable
    finite_outputs: bool
    nonfinite_outputs: int
    geometry: RoadGeometry | None


def _score(model: torch.nn.Module, batch: TripletBatch, loss_cfg: LossConfig, cfg: GateConfig,
           with_geometry: bool = True) -> _Score:
    def forward():
        output = model(batch.target)  # one forward: the photometric maps and the road geometry read it
        # Auto-masking breaks ties with random noise: both networks get the same draw.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            try:
                maps = photometric_maps(output, batch, loss_cfg)
            except GeometryInputError:  # non-finite outputs (e.g. a NaN normal) are refused
                maps = None
        return output, maps

    out, maps = _run(model, forward)
    gamma, normal = out.gamma[0], out.normal
    bad = int((~torch.isfinite(gamma)).sum()) + int((~torch.isfinite(normal)).sum())
    finite = bad == 0 and maps is not None and all(bool(torch.isfinite(m.error[m.valid]).all()) for m in maps)
    geometry = road_geometry(gamma, normal, batch, cfg) if bad == 0 and with_geometry else None
    return _Score(maps=maps, finite_outputs=finite, nonfinite_outputs=bad, geometry=geometry)


def _at_most(name: str, value: float, limit: float, detail: str) -> GateCheck:
    """A check that passes when ``value`` is measured (finite) and at most ``limit``."""
    return GateCheck(name, value, limit, math.isfinite(value) and value <= limit, detail)


def plane_height_allowed(cfg: GateConfig, parent_ratio: float | None) -> float:
    """Largest ``|h_fit / h_c - 1|`` a candidate may have: ``cfg.height_tolerance``, and no more
    than ``cfg.height_worsening`` over the parent's own (the report re-decides runs with it)."""
    parent_off = abs(parent_ratio - 1.0) if parent_ratio is not None and math.isfinite(parent_ratio) else 0.0
    return min(cfg.height_tolerance, parent_off + cfg.height_worsening)


def no_worse_than(limit: float, parent: float | None) -> float:
    """``limit``, or the parent's own value where the parent is already over it: a candidate is
    held to the limit, or to not being worse than the production it would replace."""
    return max(limit, parent) if parent is not None and math.isfinite(parent) else limit


def _limit_text(limit: float, configured: float, parent: str, unit: str) -> str:
    """``max 2.5 deg; parent 0.5570``, or where the parent is over the configured limit
    ``max 57.7312 deg, the parent's own (over the limit of 2.5)``."""
    if limit > configured:
        return f"max {limit:.4f}{unit}, the parent's own (over the limit of {configured})"
    return f"max {configured}{unit}; parent {parent}"


def _fmt(x: float | None, spec: str = ".4f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, spec)


def _reference_check(candidate: torch.nn.Module, parent: torch.nn.Module, reference: TripletBatch | None,
                     loss_cfg: LossConfig, cfg: GateConfig, metrics: dict[str, float | int | None]) -> GateCheck:
    """``reference_photometric``: the candidate's photometric error on the camera's reference
    triplets no more than ``cfg.reference_margin`` above the parent's, on their common mask."""
    if reference is None:
        return GateCheck("reference_photometric", None, None, True, "reference_photometric: skipped (no reference given)")
    if reference.poses is None:
        raise GeometryInputError("reference: the gate scores both networks with fixed poses; the batch has none")
    e_par, e_cand, fraction = common_mask_errors(_score(parent, reference, loss_cfg, cfg, with_geometry=False).maps,
                                                 _score(candidate, reference, loss_cfg, cfg, with_geometry=False).maps)
    rise = (e_cand - e_par) / max(e_par, 1e-12) if math.isfinite(e_par) else math.nan
    metrics.update(reference_triplets=int(reference.frames.shape[0]), parent_reference_photometric=e_par,
                   candidate_reference_photometric=e_cand, reference_mask_fraction=fraction,
                   reference_change=rise)
    # record only (inf) never refuses, not even where the parent's own score is not finite
    ok = rise <= cfg.reference_margin if math.isfinite(rise) else math.isinf(cfg.reference_margin)
    return GateCheck(
        "reference_photometric", rise, cfg.reference_margin, ok,
        f"photometric error on {int(reference.frames.shape[0])} reference triplets of earlier jobs "
        f"{_fmt(e_cand, '.5f')} vs parent {_fmt(e_par, '.5f')} on the {fraction:.1%} of pixels both keep: "
        f"change {rise:+.2%} {'within' if ok else 'over'} the allowed {cfg.reference_margin:+.2%}")


def evaluate_gate(candidate: torch.nn.Module, parent: torch.nn.Module, heldout: TripletBatch,
                  loss_cfg: LossConfig, cfg: GateConfig, canary: Canary | None = None,
                  reference: TripletBatch | None = None) -> GateResult:
    """Compare ``candidate`` with ``parent``; see the module docstring for every check.

    Args:
        candidate: the adapted network (GfM-like: ``model(image) -> GfMOutput``).
        parent: the network it was adapted from.
        heldout: triplets never trained on, with fixed poses (given or estimated), the
            camera's ``normal_ref`` and ``camera_height``, on the networks' device.
        loss_cfg: the objective whose photometric terms are compared.
        cfg: thresholds.
        canary: frames with ground truth (:func:`load_canary`); None skips the canary checks
            (recorded as skipped, passing).
        reference: the camera's reference triplets (:func:`adaptation.gate.reference_batch`:
            held-out triplets of the jobs that made the parent, with fixed poses); None skips
            the ``reference_photometric`` check (recorded as skipped, passing).

    Returns:
        :class:`GateResult` with every check, and one reason per failed check.

    Raises:
        GeometryInputError: if ``heldout`` carries no poses.
    """
    if heldout.poses is None:
        raise GeometryInputError("heldout: the gate scores both networks with fixed poses; the batch has none")
    B = int(heldout.frames.shape[0])
    checks: list[GateCheck] = []
    metrics: dict[str, float | int | None] = {"heldout_triplets": B}

    bad = nonfinite_tensors(candidate)
    metrics["nonfinite_tensors"] = len(bad)
    checks.append(GateCheck("finite_weights", float(len(bad)), 0.0, not bad,
                            "all weights finite" if not bad else
                            f"non-finite weights in {len(bad)} tensors (e.g. {bad[0]})"))
    changed = _changed_tensors(candidate, parent)
    metrics["changed_tensors"] = changed
    checks.append(GateCheck("weights_changed", float(changed), 0.0, changed > 0,
                            f"{changed} weight tensors differ from the parent's" if changed else
                            "no applied step: the candidate's weights are bitwise identical to the parent's"))

    par = _score(parent, heldout, loss_cfg, cfg)
    cand = _score(candidate, heldout, loss_cfg, cfg)
    e_par, e_cand, fraction = common_mask_errors(par.maps, cand.maps)
    metrics.update(parent_photometric=e_par, candidate_photometric=e_cand, photometric_mask_fraction=fraction,
                   parent_mask_fraction=mask_fraction(par.maps), candidate_mask_fraction=mask_fraction(cand.maps),
                   candidate_nonfinite_outputs=cand.nonfinite_outputs)
    checks.append(GateCheck("finite_outputs", float(cand.nonfinite_outputs), 0.0, cand.finite_outputs,
                            "held-out outputs and photometric error finite" if cand.finite_outputs else
                            f"non-finite outputs on held-out frames ({cand.nonfinite_outputs} values; "
                            f"photometric {_fmt(e_cand)})"))

    gain = (e_par - e_cand) / max(e_par, 1e-12) if math.isfinite(e_par) else math.nan
    metrics["relative_improvement"] = gain
    ok = math.isfinite(gain) and gain > cfg.margin
    checks.append(GateCheck(
        "photometric", gain, cfg.margin, ok,
        f"held-out photometric error {_fmt(e_cand, '.5f')} vs parent {_fmt(e_par, '.5f')} on the {fraction:.1%} of "
        f"pixels both keep: gain {gain:+.2%} {'>' if ok else 'is not above'} the required {cfg.margin:+.2%}"))

    checks.append(_reference_check(candidate, parent, reference, loss_cfg, cfg, metrics))

    pg, cg = par.geometry, cand.geometry
    for prefix, geo in (("parent", pg), ("candidate", cg)):
        metrics[f"{prefix}_normal_deg"] = None if geo is None else geo.normal_deg
        metrics[f"{prefix}_plane_height_ratio"] = None if geo is None else geo.height_ratio
        metrics[f"{prefix}_plane_normal_deg"] = None if geo is None else geo.plane_normal_deg
        metrics[f"{prefix}_road_gamma_gradient"] = None if geo is None else geo.gamma_gradient
        metrics[f"{prefix}_road_points"] = None if geo is None else geo.road_points
    p = (lambda attr: _fmt(getattr(pg, attr))) if pg is not None else (lambda attr: "n/a")

    if cg is None:
        for name, thr in (("normal", cfg.max_normal_deg), ("plane_height", cfg.height_tolerance),
                          ("plane_normal", cfg.plane_normal_tolerance_deg),
                          ("road_gamma_flat", cfg.max_road_gamma_gradient)):
            checks.append(GateCheck(name, None, thr, False, f"{name}: not measured (non-finite outputs)"))
    else:
        checks.append(_at_most(
            "normal", cg.normal_deg, cfg.max_normal_deg,
            f"road normal {cg.normal_deg:.2f} deg from the mounting normal, median over frames "
            f"(max {cfg.max_normal_deg} deg; parent {p('normal_deg')})"))
        hr = cg.height_ratio
        allowed = plane_height_allowed(cfg, None if pg is None else pg.height_ratio)
        ok = math.isfinite(hr) and abs(hr - 1.0) <= allowed
        checks.append(GateCheck(
            "plane_height", hr, allowed, ok,
            f"RANSAC road plane of the predicted road points implies a camera height {_fmt(hr, '.3f')} x the "
            f"configured one, median over {cg.measured_frames} measured frames (allowed +-{allowed:.3f}: at most "
            f"{cfg.height_tolerance} and no more than {cfg.height_worsening} worse than the parent's "
            f"{p('height_ratio')}"
            f"{'' if math.isfinite(hr) else f'; fewer than half the frames measured, median road points {cg.road_points}'})"))
        limit = no_worse_than(cfg.plane_normal_tolerance_deg, None if pg is None else pg.plane_normal_deg)
        checks.append(_at_most(
            "plane_normal", cg.plane_normal_deg, limit,
            f"RANSAC road plane {_fmt(cg.plane_normal_deg, '.2f')} deg from the normal head, median over frames "
            f"({_limit_text(limit, cfg.plane_normal_tolerance_deg, p('plane_normal_deg'), ' deg')})"))
        limit = no_worse_than(cfg.max_road_gamma_gradient, None if pg is None else pg.gamma_gradient)
        checks.append(_at_most(
            "road_gamma_flat", cg.gamma_gradient, limit,
            f"road gamma gradient (median of max(|dg/du| fx, |dg/dv| fy) in the road ROI) {_fmt(cg.gamma_gradient)}, "
            f"median over frames ({_limit_text(limit, cfg.max_road_gamma_gradient, p('gamma_gradient'), '')})"))

    if canary is None:
        for name in ("canary_gamma", "canary_depth"):
            checks.append(GateCheck(name, None, None, True, f"{name}: skipped (no canary given)"))
    else:
        size = input_size(parent.config)  # where the parent's fit, and the canary's ratio limits, hold
        pga, pda = canary_scores(parent, canary, size)
        cga, cda = canary_scores(candidate, canary, size)
        metrics.update(parent_canary_gamma_abs_diff=pga, candidate_canary_gamma_abs_diff=cga,
                       parent_canary_depth_abs_rel=pda, candidate_canary_depth_abs_rel=cda,
                       canary_frames=len(canary))
        for name, c, pv, margin, floor, what in (
                ("canary_gamma", cga, pga, cfg.canary_margin, cfg.canary_gamma_floor, "gamma Abs Diff"),
                ("canary_depth", cda, pda, cfg.canary_depth_margin, cfg.canary_depth_floor, "depth Abs Rel")):
            limit = pv * (1.0 + margin) + floor
            ok = math.isfinite(c) and math.isfinite(limit) and c <= limit
            checks.append(GateCheck(
                name, c, limit, ok,
                f"canary {what} {_fmt(c)} vs parent {_fmt(pv)} on {len(canary)} synthetic frames "
                f"(limit {_fmt(limit)} = parent x {1 + margin:g} + {floor:g})"))

    reasons = tuple(c.detail for c in checks if not c.passed)
    return GateResult(passed=not reasons, checks=tuple(checks), reasons=reasons, metrics=metrics)
