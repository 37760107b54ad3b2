"""Each default is written once (issue 22): the service's settings and the CLI take the gate's,
the motion gate's, the held-out split's and the loop's (learning rate, batch, seed) defaults from
the library's configs, so a change to a config reaches every entry point. This test fails when
one of them writes its own number that differs from the config's (one equal to it, or a setting
that ``gate_config()`` forgets to pass on, goes unseen here)."""

from __future__ import annotations

import dataclasses

import pytest

from adaptation.gate import GateConfig
from adaptation.losses import LossConfig
from adaptation.training import BASE_TRAINING_LR, TrainConfig
from adaptation.triplets import MotionConfig, PoseMode, SourceConfig
from gfm_service.cli import build_parser
from gfm_service.settings import Settings


def test_the_services_gate_and_split_defaults_are_the_librarys():
    settings = Settings()
    assert settings.gate_config() == GateConfig()  # every threshold the service sets, at its default
    assert (settings.min_motion, settings.min_translation_m) == dataclasses.astuple(MotionConfig())
    assert (settings.heldout_fraction, settings.gate_max_triplets) == (SourceConfig.heldout_fraction,
                                                                       SourceConfig.max_heldout)


def test_the_clis_split_default_is_the_librarys():
    args = build_parser().parse_args(["adapt", "--clip", "c", "--out", "o.safetensors", "--steps", "1"])
    assert args.heldout_fraction == SourceConfig.heldout_fraction


def test_the_learning_rate_batch_and_seed_are_the_loops_everywhere():
    """The service, ``gfm adapt`` and the loop adapt with one learning rate, batch size and seed;
    ``gfm train`` trains at BASE_TRAINING_LR with the same batch, checkpoint period and seed."""
    settings = Settings()
    assert (settings.learning_rate, settings.batch_size, settings.seed_adaptation) == (
        TrainConfig.lr, TrainConfig.batch_size, TrainConfig.seed)
    adapt = build_parser().parse_args(["adapt", "--clip", "c", "--out", "o.safetensors", "--steps", "1"])
    train = build_parser().parse_args(["train", "--clips", "c", "--out", "o.safetensors", "--steps", "1"])
    assert (adapt.lr, adapt.batch_size, adapt.seed, adapt.checkpoint_every) == (
        TrainConfig.lr, TrainConfig.batch_size, TrainConfig.seed, TrainConfig.checkpoint_every)
    assert (train.lr, train.batch_size, train.seed) == (BASE_TRAINING_LR, TrainConfig.batch_size, TrainConfig.seed)
    assert adapt.poses == train.poses == PoseMode.auto.value


def test_a_stored_job_spec_never_holds_auto():
    from pydantic import ValidationError

    from gfm_service.schemas.adaptations import JobSpec

    spec = dict(camera_id="c", source="clips", clip_ids=[1], base_version=1, steps=1, time_budget_s=None,
                promote=False, learning_rate=1e-4, adapt_mode="adapter")
    assert JobSpec(**spec, pose_mode="estimated").pose_mode is PoseMode.estimated
    with pytest.raises(ValidationError, match="never auto"):
        JobSpec(**spec, pose_mode="auto")


def test_the_keep_weight_is_the_objectives_everywhere():
    """The service's GFM_ADAPT_KEEP_WEIGHT and ``gfm adapt --keep`` start at ``LossConfig.w_keep``, and
    the worker's job config carries the setting into the objective."""
    from gfm_service.worker.process import adapt_config
    from gfm_service.schemas.adaptations import JobSpec

    adapt = build_parser().parse_args(["adapt", "--clip", "c", "--out", "o.safetensors", "--steps", "1"])
    assert Settings().adapt_keep_weight == adapt.keep == LossConfig.w_keep
    spec = JobSpec(camera_id="c", source="clips", clip_ids=[1], base_version=1, steps=1, time_budget_s=None,
                   promote=False, learning_rate=1e-4, adapt_mode="adapter", pose_mode="estimated")
    assert adapt_config(Settings(), spec, 1.0).loss == LossConfig()
    assert adapt_config(Settings(adapt_keep_weight=0.5), spec, 1.0).loss == LossConfig(w_keep=0.5)
    from pydantic import ValidationError

    for bad in (-1.0, float("inf"), float("nan")):  # refused at start-up, not at a job's first step
        with pytest.raises(ValidationError):
            Settings(adapt_keep_weight=bad)
