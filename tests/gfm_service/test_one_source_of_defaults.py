"""Each default is written once (issue 22): the service's settings and the CLI take the gate's,
the motion gate's and the held-out split's defaults from the library's configs, so a change to a
config reaches every entry point. This test fails when one of them writes its own number."""

from __future__ import annotations

import dataclasses

from adaptation.gate import GateConfig
from adaptation.triplets import MotionConfig, SourceConfig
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
