"""The acceptance gate (adaptation/gate/) on the real shipped base model.

Bad candidates are the base wrapped in small modules that perturb its outputs
(models/gfm.py GfMOutput); each must be rejected by a named check, with its number. A
candidate genuinely adapted on a held-out synthetic domain must be accepted (slow).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from adaptation.batch import TripletBatch
from models.camera import scale_intrinsics
from models.images import resize_rgb
from adaptation.gate import CHECK_NAMES, GateConfig, evaluate_gate, load_canary
from adaptation.losses import LossConfig
from adaptation.synthetic.domains import DOMAINS, render_clip
from models.checkpoint import load_checkpoint
from models.geometry import depth_from_gamma, normal_from_pitch_roll, pixel_rays
from models.gfm import NUM_SCALES, GfMOutput
from models.registry import default_weights_path

SIZE = (128, 64)  # test input (w, h); the base runs at 320x96 but accepts multiples of 32
LOSS = LossConfig(use_homography_loss=True)
CFG = GateConfig()


# ------------------------------------------------------------------ candidates


def _roll(normal: torch.Tensor, deg: float) -> torch.Tensor:
    """Rotate ``(B, 3)`` normals about the optical axis (camera roll) by ``deg``."""
    a = math.radians(deg)
    R = torch.tensor([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]],
                     dtype=normal.dtype, device=normal.device)
    return normal @ R.T


class Perturbed(nn.Module):
    """The base network with its outputs transformed by ``kind``.

    The wrapped base is shared (not copied): the wrapper's state keys are prefixed, so its
    weights count as "changed" and only the perturbation is under test.

    ``cameras`` maps an input shape ``(B, H, W)`` to the ``(B, 3, 3)`` intrinsics of that input,
    for the perturbations that need rays (roll with compensating gamma, scaled height).
    """

    KINDS = ("roll14", "zero", "half", "blur", "constant", "nan", "height1.3", "height6%away")

    def __init__(self, base: nn.Module, kind: str, cameras: dict[tuple[int, int, int], torch.Tensor],
                 parent_height_ratio: float = 1.0) -> None:
        super().__init__()
        assert kind in self.KINDS
        self.base, self.kind, self.cameras = base, kind, cameras
        self.config = base.config
        # "height6%away": 6 % of metric scale lost in the direction away from the true height
        # (from the parent's own measured ratio), so it is a worsening whichever side the parent is on
        self.height_factor = (1.3 if kind == "height1.3" else 1.06 if parent_height_ratio >= 1.0 else 1 / 1.06)

    def _rays(self, B: int, H: int, W: int, full: tuple[int, int]) -> torch.Tensor:
        K = self.cameras[(B, full[0], full[1])].numpy()
        Ks = torch.from_numpy(scale_intrinsics(K, (full[1], full[0]), (W, H))).float()
        return pixel_rays(Ks, H, W)  # (B, 3, H, W)

    def forward(self, image: torch.Tensor, num_scales: int = NUM_SCALES) -> GfMOutput:
        out = self.base(image, num_scales=num_scales)
        B, _, H0, W0 = image.shape
        n = out.normal
        gammas = []
        for s, g in enumerate(out.gamma):
            B, _, H, W = g.shape
            if self.kind == "roll14":
                n2 = _roll(n, 14.0)
                g = g + torch.einsum("bc,bchw->bhw", n2 - n, self._rays(B, H, W, (H0, W0))).unsqueeze(1)
            elif self.kind.startswith("height"):  # the road floats at this factor x the height
                nr = torch.einsum("bc,bchw->bhw", n, self._rays(B, H, W, (H0, W0))).unsqueeze(1)
                g = (g - nr) / self.height_factor + nr
            elif self.kind == "zero":
                g = torch.zeros_like(g)
            elif self.kind == "half":
                g = 0.5 * g
            elif self.kind == "blur":
                k = max(3, 9 >> s) | 1  # 9x9 box at full resolution
                g = F.avg_pool2d(F.pad(g, (k // 2,) * 4, mode="replicate"), k, stride=1)
            elif self.kind == "constant":
                g = torch.full_like(g, 0.05)
            elif self.kind == "nan":
                g = g * math.nan
            gammas.append(g)
        if self.kind == "roll14":
            n = _roll(n, 14.0)
        elif self.kind == "constant":
            n = torch.tensor([[0.0, -1.0, 0.0]]).expand_as(n)
        return GfMOutput(gamma=gammas, sigmoid=out.sigmoid, normal=n, logits=out.logits)


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def base() -> nn.Module:
    torch.manual_seed(0)
    return load_checkpoint(default_weights_path()).model.eval()


def make_batch(images: list[np.ndarray], targets: list[int], K: np.ndarray, size: tuple[int, int],
               camera_height: float, normal_ref: list[float], poses: np.ndarray) -> TripletBatch:
    """Triplets ``[t-1, t, t+1]`` at model ``size`` (w, h) with given poses (camera-to-world)."""
    h0, w0 = images[0].shape[:2]
    w, h = size
    img = lambda i: resize_rgb(images[i], w, h).astype(np.float32).transpose(2, 0, 1) / 255.0  # noqa: E731
    frames = np.stack([np.stack([img(t - 1), img(t), img(t + 1)]) for t in targets])
    rel = np.stack([np.stack([np.linalg.inv(poses[t + o]) @ poses[t] for o in (-1, 1)]) for t in targets])
    B = len(targets)
    return TripletBatch(
        frames=torch.from_numpy(frames).float(),
        K=torch.from_numpy(np.repeat(scale_intrinsics(K, (w0, h0), (w, h))[None], B, axis=0)).float(),
        camera_height=torch.full((B,), float(camera_height)),
        normal_ref=torch.tensor([list(normal_ref)] * B, dtype=torch.float32),
        poses=torch.from_numpy(rel).float(),
    )


def _clip_batch(domain: str, n_frames: int, seed: int, targets: list[int], size: tuple[int, int],
                render_size: tuple[int, int] = (640, 192)):
    frames = render_clip(domain, n_frames, seed=seed, width=render_size[0], height=render_size[1])
    cam = DOMAINS[domain].camera
    n_ref = normal_from_pitch_roll(cam.pitch_deg, cam.roll_deg, dtype=torch.float64)[0].tolist()
    images, poses = [f.image for f in frames], np.stack([f.pose for f in frames])
    make = lambda t: make_batch(images, t, frames[0].K, size, frames[0].camera_height, n_ref, poses)  # noqa: E731
    return make, make(targets)


@pytest.fixture(scope="module")
def heldout():
    """Two held-out triplets of a base-training domain (kitti-like), given poses, 128x64."""
    return _clip_batch("kitti-like", 5, seed=11, targets=[1, 3], size=SIZE)[1]


@pytest.fixture(scope="module")
def canary():
    return load_canary()


@pytest.fixture(scope="module")
def cameras(heldout, canary):
    """Intrinsics of every input the gate feeds a model: held-out frames and canary frames."""
    B, _, H, W = heldout.target.shape
    cw, ch = 320, 96  # the base's nominal input: the canary runs there
    Kc = scale_intrinsics(canary.K, (canary.images.shape[2], canary.images.shape[1]), (cw, ch))
    return {(B, H, W): heldout.K.clone(), (len(canary), ch, cw): torch.from_numpy(Kc).float()}


# ------------------------------------------------------------------ unit tests


def test_config_defaults_and_validation():
    cfg = GateConfig()
    assert cfg.margin > 0 and cfg.max_normal_deg <= 5.0
    with pytest.raises(ValueError):
        GateConfig(margin=1.5)
    with pytest.raises(ValueError):
        GateConfig(max_normal_deg=0.0)
    with pytest.raises(ValueError):
        GateConfig(height_tolerance=-0.1)
    with pytest.raises(ValueError):
        GateConfig(canary_margin=math.nan)


def test_canary_is_shipped_small_and_exact(canary):
    from adaptation.gate import CANARY_PATH

    assert CANARY_PATH.stat().st_size < 1.5e6
    assert len(canary) == 6 and canary.images.shape[1:] == (192, 640, 3)
    assert set(canary.domains) <= {"kitti-like", "urban-curbs", "suburban-slopes", "rural-rough-pitched"}
    # The stored ground truth obeys d = h_c / (gamma - n . r) (METHOD.md identity 1) to float16 precision.
    K = torch.from_numpy(canary.K)
    d = depth_from_gamma(torch.from_numpy(canary.gamma).double()[:, None], K, torch.from_numpy(canary.normal),
                         torch.from_numpy(canary.camera_height)).depth[:, 0].numpy()
    m = canary.valid & (canary.depth < 80)
    assert np.median(np.abs(d[m] - canary.depth[m]) / canary.depth[m]) < 2e-3


def test_roll_candidate_keeps_depth(base, heldout, cameras):
    """The tilted-normal candidate is the gauge freedom: its depth equals the base's."""
    cand = Perturbed(base, "roll14", cameras)
    with torch.no_grad():
        a, b = base(heldout.target), cand(heldout.target)
    ang = torch.rad2deg(torch.acos((a.normal * b.normal).sum(-1).clamp(-1, 1)))
    assert torch.allclose(ang, torch.full_like(ang, 14.0), atol=0.05)  # roll about z; n is not exactly -y
    da = depth_from_gamma(a.gamma[0], heldout.K, a.normal, heldout.camera_height)
    db = depth_from_gamma(b.gamma[0], heldout.K, b.normal, heldout.camera_height)
    both = da.valid & db.valid
    assert both.float().mean() > 0.5
    rel = ((db.depth - da.depth).abs() / da.depth)[both]
    assert float(rel.max()) < 1e-3
    assert float((b.gamma[0] - a.gamma[0]).abs().mean()) > 0.03  # gamma itself moved a lot


def test_height_candidate_scales_depth(base, heldout, cameras):
    cand = Perturbed(base, "height1.3", cameras)
    with torch.no_grad():
        a, b = base(heldout.target), cand(heldout.target)
    da = depth_from_gamma(a.gamma[0], heldout.K, a.normal, heldout.camera_height)
    db = depth_from_gamma(b.gamma[0], heldout.K, b.normal, heldout.camera_height, max_depth=1300.0)
    ratio = (db.depth / da.depth)[da.valid]
    assert torch.allclose(ratio, torch.full_like(ratio, 1.3), rtol=1e-3)


@pytest.fixture(scope="module")
def base_vs_itself(base, heldout, canary):
    return evaluate_gate(base, base, heldout, LOSS, CFG, canary)


def test_base_vs_itself_only_fails_noop_and_tie(base_vs_itself):
    r = base_vs_itself
    assert [c.name for c in r.checks] == list(CHECK_NAMES)
    assert not r.passed
    assert set(r.failed) == {"weights_changed", "photometric"}, r.reasons
    assert r.check("photometric").value == 0.0  # identical score: a tie fails a positive margin
    assert r.check("weights_changed").value == 0.0
    assert "no applied step" in r.check("weights_changed").detail
    assert len(r.reasons) == 2
    # every geometric check is measured on the base and passes with room to spare
    assert r.check("normal").value < 0.5 * CFG.max_normal_deg
    assert abs(r.check("plane_height").value - 1.0) < 0.5 * CFG.height_tolerance
    assert r.check("plane_normal").value < 0.5 * CFG.plane_normal_tolerance_deg
    assert r.check("road_gamma_flat").value < 0.75 * CFG.max_road_gamma_gradient
    assert r.check("canary_gamma").value == pytest.approx(r.metrics["parent_canary_gamma_abs_diff"])


def test_noop_copy_rejected(base, heldout):
    """A deep copy with no applied step is bitwise identical: not a new version."""
    r = evaluate_gate(copy.deepcopy(base), base, heldout, LOSS, CFG)
    assert not r.passed and "weights_changed" in r.failed
    assert r.check("weights_changed").value == 0.0
    assert r.check("canary_gamma").passed and "skipped" in r.check("canary_gamma").detail


# (kind, the check that must fail, predicate on its value)
BAD = [
    ("roll14", "normal", lambda v: v > 12.0),  # the median frame: the roll shows on every frame
    ("roll14", "plane_normal", lambda v: v > 10.0),
    ("roll14", "road_gamma_flat", lambda v: v > 0.2),
    ("zero", "canary_gamma", None),
    ("zero", "photometric", lambda v: v < 0.0),
    ("half", "photometric", lambda v: v < 0.0),
    ("half", "canary_depth", None),
    ("blur", "photometric", lambda v: v < CFG.margin),  # blurring is no gain; the canary barely sees it
    ("constant", "plane_normal", lambda v: v > 2.0),
    ("constant", "canary_depth", None),
    ("nan", "finite_outputs", lambda v: v > 0),
    ("height1.3", "plane_height", lambda v: v > 1.25),  # 1.3 x the parent's own ratio
    ("height1.3", "road_gamma_flat", lambda v: v > 0.2),
    # within the absolute tolerance (0.1), but 6 % of the parent's metric scale lost
    ("height6%away", "plane_height", lambda v: 0.05 < abs(v - 1.0) < 0.1),
]


@pytest.fixture(scope="module")
def bad_results(base, heldout, canary, cameras, base_vs_itself):
    ratio = base_vs_itself.check("plane_height").value
    return {kind: evaluate_gate(Perturbed(base, kind, cameras, ratio), base, heldout, LOSS, CFG, canary)
            for kind in Perturbed.KINDS}


@pytest.mark.parametrize("kind,check,predicate", BAD, ids=[f"{k}-{c}" for k, c, _ in BAD])
def test_bad_candidate_rejected_by(bad_results, kind, check, predicate):
    r = bad_results[kind]
    assert not r.passed
    c = r.check(check)
    assert not c.passed, (kind, check, c)
    assert c.detail in r.reasons
    if predicate is not None:
        assert predicate(c.value), (kind, c)
    elif c.value is not None and c.threshold is not None:  # canary: past the parent-relative limit
        assert c.value > c.threshold, (kind, c)
    # JSON-safe report with every number
    doc = r.as_dict()
    assert all(isinstance(v, (int, float, type(None))) for v in doc["metrics"].values())


def test_nan_weights_rejected(base, heldout):
    broken = copy.deepcopy(base)
    with torch.no_grad():
        next(broken.parameters()).fill_(math.nan)
    r = evaluate_gate(broken, base, heldout, LOSS, CFG)
    assert not r.passed
    assert r.check("finite_weights").value >= 1 and not r.check("finite_weights").passed
    doc = r.as_dict()
    assert doc["metrics"]["candidate_photometric"] is None  # non-finite -> None
    assert not doc["checks"][CHECK_NAMES.index("normal")]["passed"]


def test_heldout_without_poses_is_refused(base, heldout):
    from models.checks import GeometryInputError

    no_poses = TripletBatch(heldout.frames, heldout.K, heldout.camera_height, heldout.normal_ref)
    with pytest.raises(GeometryInputError):
        evaluate_gate(base, base, no_poses, LOSS, CFG)


# ------------------------------------------------------------------ a genuine adaptation


ADAPT_SIZE = (320, 96)  # the base's own input size: the normal head is trained there
ADAPT_STEPS = 20


@pytest.mark.slow
def test_genuinely_adapted_candidate_accepted(base, canary):
    """Given-pose adaptation with L_homo on a held-out domain (low-pitched-bumpy) passes the gate."""
    from adaptation.step import adaptation_step

    torch.manual_seed(0)
    make, heldout = _clip_batch("low-pitched-bumpy", 14, seed=0, targets=[11, 12], size=ADAPT_SIZE,
                                render_size=ADAPT_SIZE)
    model = copy.deepcopy(base)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-2)
    rng = np.random.default_rng(0)
    applied = 0
    for _ in range(ADAPT_STEPS):
        batch = make(sorted(rng.choice(np.arange(1, 10), 2, replace=False).tolist()))
        applied += adaptation_step(model, batch, opt, LOSS, max_grad_norm=5.0).updated
    assert applied == ADAPT_STEPS
    r = evaluate_gate(model, base, heldout, LOSS, CFG, canary)
    print({c.name: (c.value, c.threshold) for c in r.checks})
    assert r.passed, r.reasons
    assert r.check("photometric").value > 0.2  # a new camera: a large gain
    assert r.metrics["candidate_normal_deg"] < r.metrics["parent_normal_deg"]


def test_both_networks_are_scored_on_one_common_mask():
    """A candidate worse than its parent on every pixel it keeps, which masks out the rest (where
    the parent is worse): on their own masks it would look 71 % better, on the common mask it is
    3x worse, and the mask's share is reported."""
    from adaptation.gate import common_mask_errors
    from adaptation.losses import PathError

    left = torch.zeros(1, 1, 4, 8, dtype=torch.bool)
    left[..., :4] = True
    parent = PathError(error=torch.where(left, 0.01, 0.2), valid=torch.ones_like(left))
    candidate = PathError(error=torch.where(left, 0.03, 0.5), valid=left)
    own = lambda p: float(p.error[p.valid].mean())  # noqa: E731 - what each network's own mask gave
    assert own(candidate) < own(parent) * 0.3
    e_par, e_cand, fraction = common_mask_errors([parent], [candidate])
    assert e_par == pytest.approx(0.01) and e_cand == pytest.approx(0.03) and fraction == pytest.approx(0.5)
    assert math.isnan(common_mask_errors([parent], None)[0])


def test_one_odd_frame_neither_rejects_nor_passes_alone():
    """The geometric numbers are medians over the frames measured: one outlier frame (a truck in
    the road region) moves them little, and fewer than half measured is no measurement."""
    from adaptation.gate.road_geometry import _robust

    assert _robust([1.01, 1.02, 0.99, 1.6, 1.0]) == pytest.approx(1.01)
    assert _robust([1.01, math.nan, 1.03, 1.0]) == pytest.approx(1.01)
    assert math.isnan(_robust([1.0, math.nan, math.nan, math.nan]))


def test_the_road_geometry_leaves_the_cameras_static_mask_out():
    """A bonnet in the bottom quarter of every frame, which the network reads as a surface
    rising 22 degrees off the road: it is most of the gate's road region, so the road plane fitted
    there is the bonnet's; with the camera's static mask it is the road's."""
    from adaptation.gate.road_geometry import road_geometry
    from models.static_mask import StaticMask

    B, H, W = 2, 96, 320
    K = torch.tensor([[200.0, 0.0, 160.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]]).expand(B, 3, 3)
    normal = torch.tensor([[0.0, -1.0, 0.0]]).expand(B, 3)
    gamma = torch.zeros(B, 1, H, W)
    gamma[..., 3 * H // 4:, :] = 0.4  # height over the road = 0.4 x depth: a plane tilted atan(0.4)
    bonnet = StaticMask.from_lists([[[0, 0.75], [1, 0.75], [1, 1], [0, 1]]])
    frames = torch.rand(B, 3, 3, H, W)

    def measured(static_mask: torch.Tensor | None):  # noqa: ANN202
        batch = TripletBatch(frames=frames, K=K.clone(), camera_height=torch.full((B,), 1.65), normal_ref=normal.clone(),
                             poses=None, static_mask=static_mask)
        return road_geometry(gamma, normal, batch, GateConfig())

    unmasked = measured(None)
    masked = measured(torch.from_numpy(bonnet.mask(H, W)).expand(B, 1, H, W).clone())
    assert unmasked.plane_normal_deg > GateConfig().plane_normal_tolerance_deg
    assert masked.plane_normal_deg < 0.1 and masked.height_ratio == pytest.approx(1.0, abs=1e-3)
    assert masked.road_points < unmasked.road_points and masked.measured_frames == B


def test_flatness_is_held_to_the_limit_or_to_a_parent_already_over_it(base, heldout, canary, cameras, bad_results):
    """A candidate over the absolute flatness limit is refused against a flat parent, but not for
    what a parent already over the limit does itself (it must only not be worse)."""
    tilted = Perturbed(base, "height1.3", cameras)
    worse = Perturbed(base, "roll14", cameras)
    own = bad_results["height1.3"].check("road_gamma_flat")
    assert not own.passed and own.threshold == CFG.max_road_gamma_gradient  # against the flat base
    parent_value = bad_results["roll14"].check("road_gamma_flat").value
    against_worse = evaluate_gate(tilted, worse, heldout, LOSS, CFG, canary).check("road_gamma_flat")
    assert own.value < parent_value and against_worse.passed and against_worse.threshold == parent_value
    reverse = evaluate_gate(worse, tilted, heldout, LOSS, CFG, canary).check("road_gamma_flat")
    assert not reverse.passed  # worse than its (over-the-limit) parent: refused


# ------------------------------------------------------------------ the camera's reference triplets


def _batch_marked(n: int, mark: float, size: tuple[int, int] = (8, 4)) -> TripletBatch:
    """``n`` triplets whose every pixel of triplet ``i`` is ``mark + i / 100``, identity poses."""
    w, h = size
    frames = (mark + torch.arange(n, dtype=torch.float32) / 100).view(n, 1, 1, 1, 1).expand(n, 3, 3, h, w)
    K = torch.tensor([[4.0, 0.0, 3.5], [0.0, 4.0, 1.5], [0.0, 0.0, 1.0]]).expand(n, 3, 3)
    return TripletBatch(frames=frames.contiguous(), K=K.contiguous(), camera_height=torch.full((n,), 1.5),
                        normal_ref=torch.tensor([[0.0, -1.0, 0.0]]).expand(n, 3).contiguous(),
                        poses=torch.eye(4).expand(n, 2, 4, 4).contiguous())


def test_reference_batch_spreads_over_jobs_oldest_included():
    from adaptation.gate import reference_batch
    from models.checks import GeometryInputError

    jobs = [_batch_marked(5, 0.1), _batch_marked(2, 0.5), _batch_marked(1, 0.8)]
    ref = reference_batch(jobs, max_triplets=6)
    marks = [round(float(v), 2) for v in ref.frames[:, 0, 0, 0, 0]]
    assert marks == [0.1, 0.11, 0.12, 0.5, 0.51, 0.8]  # 3 + 2 + 1: every job, oldest first
    assert [round(float(v), 2) for v in reference_batch(jobs, 2).frames[:, 0, 0, 0, 0]] == [0.1, 0.5]
    assert reference_batch(jobs, 100).frames.shape[0] == 8
    assert reference_batch([], 8) is None
    with pytest.raises(GeometryInputError, match="sizes differ"):
        reference_batch([_batch_marked(1, 0.1), _batch_marked(1, 0.1, size=(16, 8))])
    no_poses = _batch_marked(1, 0.1)
    with pytest.raises(GeometryInputError, match="poses"):
        reference_batch([TripletBatch(no_poses.frames, no_poses.K, no_poses.camera_height, no_poses.normal_ref)])


def test_reference_check_refuses_a_candidate_worse_on_earlier_jobs(base, heldout, cameras):
    """A candidate that loses on the reference triplets fails ``reference_photometric`` (the
    halved gamma: a worse warp everywhere), with its rise; an unchanged parent passes it at 0;
    ``reference_margin=inf`` records the numbers and never refuses; no reference skips it."""
    half = Perturbed(base, "half", cameras)
    strict = GateConfig(reference_margin=0.02)
    r = evaluate_gate(half, base, heldout, LOSS, strict, reference=heldout)
    c = r.check("reference_photometric")
    assert not c.passed and c.value > 0.05 and c.threshold == 0.02
    assert r.metrics["candidate_reference_photometric"] > r.metrics["parent_reference_photometric"]
    assert r.metrics["reference_triplets"] == heldout.frames.shape[0]
    assert c.detail in r.reasons and "reference triplets" in c.detail
    lenient = evaluate_gate(half, base, heldout, LOSS, CFG, reference=heldout)  # the default: inf, record only
    assert CFG.reference_margin == math.inf and lenient.check("reference_photometric").passed
    assert lenient.check("reference_photometric").value == pytest.approx(c.value)
    same = evaluate_gate(base, base, heldout, LOSS, GateConfig(reference_margin=0.0), reference=heldout)
    assert same.check("reference_photometric").passed and same.check("reference_photometric").value == 0.0
    skipped = evaluate_gate(half, base, heldout, LOSS, strict).check("reference_photometric")
    assert skipped.passed and "skipped" in skipped.detail
    with pytest.raises(ValueError):
        GateConfig(reference_margin=-0.1)
