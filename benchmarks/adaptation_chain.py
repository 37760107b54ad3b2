"""Long drives: a chain of online jobs on one synthetic drive, against one job on all of it.

    python benchmarks/adaptation_chain.py --domain low-pitched-bumpy --frames 1000 --jobs 10 --steps 50

The drive (world seed 200 + seed) is cut into ``--jobs`` consecutive chunks. Job j adapts the
current production on chunk j alone (estimated poses, adapter mode, the service's defaults
otherwise, through ``adaptation.adapt.adapt``: triplet source, loop, gate), and its candidate
becomes production only if the gate accepts it, as a camera's stream jobs with ``promote``
would. After every job, production is scored on a drive it never saw (world seed 999, 8
frames). Then one job adapts the base on every chunk at once with the chain's total steps:
the question is whether the chain, which only ever sees 100 frames, ends as well, and whether
an accepted job is ever worse than the production it replaced (the gate's job).

With ``--replay N``, each job also trains on the last N chunks that production was adapted
on (the accepted jobs' chunks, as CoMoDA replays past samples): its triplets, and so its
held-out split and the gate's verdict, span old frames as well as new ones.

With ``--reference N``, the gate also scores each candidate on up to N reference triplets: the
held-out triplets of the accepted jobs so far, spread over them
(:func:`adaptation.gate.reference_batch`), and refuses a candidate whose photometric error there
rises more than ``--reference-margin`` over production's (``inf``: record it, never refuse).

A job whose production descends from n accepted jobs keeps ``max(1 / (n + 1), W)`` of its step
(:func:`adaptation.adapt.lineage_step_weight`; ``--min-step-weight W``, by default the service's
``GFM_ADAPT_MIN_STEP_WEIGHT``; 1: every job its whole step), so production is a running mean of
the jobs' fits.

Writes ``benchmarks/results/adaptation-chain/<domain>-seed<S>[-replay<N>][-ref<N>-m<M>][-msw<W>].json``.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import time
from pathlib import Path

import torch
from benchmarks_common import RESULTS, overrides, summarise, synthetic_clip, write_json

from adaptation.adapt import LINEAGE_MIN_STEP_WEIGHT, AdaptConfig, AdapterStart, adapt, lineage_step_weight
from adaptation.batch import TripletBatch
from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
from adaptation.gate import GateConfig, reference_batch
from adaptation.losses import LossConfig
from adaptation.training import TrainConfig
from adaptation.triplets import ClipFrames, PoseMode, SourceConfig, StaticClipError, TripletSource
from models.adapters import Adapter
from models.checkpoint import load_checkpoint
from models.config import input_size


def _score(model: torch.nn.Module, clip) -> dict:  # noqa: ANN001
    s = summarise(evaluate_model(model, [clip], EvalConfig(), name="production"))
    return {**{k: s["le80m"][k] for k in ("depth_abs_rel", "gamma_abs_diff")}, "normal_error_deg": s["normal_error_deg"]}


def _job(parent: torch.nn.Module, start: AdapterStart | None, clips: list[ClipFrames], size: tuple[int, int],
         steps: int, seed: int, gate: GateConfig, loss: LossConfig, reference: TripletBatch | None = None,
         step_weight: float = 1.0):  # noqa: ANN202
    source = TripletSource(clips, size, SourceConfig(pose_mode=PoseMode.estimated))
    cfg = AdaptConfig(train=TrainConfig(steps=steps, seed=seed, checkpoint_every=10**9), loss=loss, gate=gate,
                      step_weight=step_weight)
    return adapt(parent, source, cfg, start=start, reference=reference), source


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gfm", type=Path, default=Path("models/weights/gfm-effnet-lite0.safetensors"))
    p.add_argument("--domain", default="low-pitched-bumpy")
    p.add_argument("--frames", type=int, default=1000)
    p.add_argument("--jobs", type=int, default=10)
    p.add_argument("--steps", type=int, default=50, help="steps per chain job (the single job gets jobs x steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--replay", type=int, default=0, metavar="N",
                   help="each job also trains on the last N chunks production was adapted on (0: none)")
    p.add_argument("--reference", type=int, default=0, metavar="N",
                   help="the gate also scores up to N held-out triplets of the accepted jobs so far (0: none)")
    p.add_argument("--reference-margin", type=float, default=GateConfig.reference_margin,
                   help="allowed relative rise of the reference photometric error (inf: record only)")
    p.add_argument("--min-step-weight", type=float, default=LINEAGE_MIN_STEP_WEIGHT, metavar="W",
                   help="after n accepted jobs a candidate keeps max(1 / (n + 1), W) of its job's step "
                        "(adaptation.adapt.lineage_step_weight; default: the service's; 1: the whole step)")
    p.add_argument("--loss", nargs="*", default=[], metavar="FIELD=VALUE", help="LossConfig overrides (ablations)")
    p.add_argument("--no-one-job", action="store_true", help="skip the single job on every chunk")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--data", type=Path, default=Path("runs/bench-data"))
    p.add_argument("--out", type=Path, default=RESULTS / "adaptation-chain")
    args = p.parse_args()
    try:  # a W outside (0, 1] is refused now, not after the drive has rendered
        lineage_step_weight(0, args.min_step_weight)
    except ValueError as e:
        p.error(str(e))
    torch.set_num_threads(args.threads)

    base = load_checkpoint(args.gfm).model.eval()
    base_sha = hashlib.sha256(args.gfm.read_bytes()).hexdigest()
    size = input_size(base.config)
    drive = synthetic_clip(args.data, args.domain, args.frames, 200 + args.seed, 640, 192)
    held_out = synthetic_clip(args.data, args.domain, 8, 999, 640, 192)
    per = args.frames // args.jobs
    chunks = [ClipFrames.from_clip(drive.frames(j * per, (j + 1) * per)) for j in range(args.jobs)]

    base_score = _score(base, held_out)
    gate = GateConfig(reference_margin=args.reference_margin)
    loss = LossConfig(**overrides(args.loss))
    production, start, rows, adapted_on, references = base, None, [], [], []
    print(f"base: {base_score}", flush=True)
    for j, chunk in enumerate(chunks):
        t0 = time.perf_counter()
        replayed = adapted_on[-args.replay:] if args.replay > 0 else []
        row: dict[str, object] = {"job": j, "frames": [j * per, (j + 1) * per], "replayed_chunks": replayed,
                                  "before": _score(production, held_out)}
        try:
            reference = reference_batch(references, args.reference) if args.reference > 0 else None
            weight = lineage_step_weight(len(adapted_on), args.min_step_weight)
            row["step_weight"] = weight
            outcome, source = _job(production, start, [chunk] + [chunks[k] for k in replayed], size, args.steps,
                                    args.seed + j, gate, loss, reference, weight)
        except StaticClipError as e:
            row.update(refused=str(e), accepted=False, after=row["before"])
            rows.append(row)
            continue
        accepted = outcome.gate is not None and outcome.gate.passed
        candidate = _score(outcome.model, held_out)
        row.update(candidate=candidate, accepted=accepted, gate_reasons=list(outcome.gate.reasons),
                   gate_metrics=dict(outcome.gate.metrics), triplets=outcome.source, seconds=time.perf_counter() - t0)
        if accepted:
            adapted_on.append(j)
            references.append(source.heldout_batch())
            production = outcome.model
            start = AdapterStart(base=base, adapter=Adapter(tensors=outcome.adapter, base_sha256=base_sha,
                                                            config=outcome.model.config, provenance={}))
        row["after"] = _score(production, held_out)
        rows.append(row)
        print(f"job {j}: candidate {candidate} {'ACCEPTED' if accepted else 'rejected'}; production {row['after']} "
              f"({row['seconds']:.0f} s)", flush=True)

    one_job = None
    if not args.no_one_job:
        t0 = time.perf_counter()
        single, _ = _job(base, None, chunks, size, args.steps * args.jobs, args.seed, gate, loss)
        one_job = {"candidate": _score(single.model, held_out), "gate_reasons": list(single.gate.reasons),
                   "accepted": single.gate is not None and single.gate.passed, "seconds": time.perf_counter() - t0}
        print(f"one job on every chunk: {one_job}", flush=True)
    tag = f"-replay{args.replay}" if args.replay > 0 else ""
    tag += f"-ref{args.reference}-m{args.reference_margin:g}" if args.reference > 0 else ""
    tag += f"-msw{args.min_step_weight:g}" if args.min_step_weight < 1 else ""
    tag += "".join(f"-{item}" for item in args.loss)
    write_json(args.out / f"{args.domain}-seed{args.seed}{tag}.json", {
        "domain": args.domain, "frames": args.frames, "jobs": args.jobs, "steps_per_job": args.steps, "replay": args.replay,
        "reference": args.reference,
        "reference_margin": args.reference_margin if math.isfinite(args.reference_margin) else None,
        "seed": args.seed, "min_step_weight": args.min_step_weight, "loss_overrides": args.loss,
        "base": base_score, "chain": rows, "one_job": one_job,
        "final_production": rows[-1]["after"] if rows else base_score})


if __name__ == "__main__":
    main()
