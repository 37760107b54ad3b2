"""adaptation/augment.py: the sensor model of base training."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from adaptation.augment import SensorAugmentConfig, base_training_augment, colour_jitter, sensor_augment

NONE = SensorAugmentConfig(exposure=(1.0, 1.0), tone_gamma=(1.0, 1.0), white_balance=(1.0, 1.0),
                           vignetting=(0.0, 0.0), blur_prob=0.0, read_noise=(0.0, 0.0), shot_noise=(0.0, 0.0),
                           jpeg_prob=0.0)


def _images() -> torch.Tensor:
    return torch.rand(4, 3, 32, 64, generator=torch.Generator().manual_seed(0)) * 0.8 + 0.1


def test_a_neutral_sensor_changes_nothing():
    x = _images()
    torch.testing.assert_close(sensor_augment(x, torch.Generator().manual_seed(1), NONE), x)


def test_each_part_of_the_sensor_model_acts_alone():
    x = _images()
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    dark = sensor_augment(x, g(), replace(NONE, exposure=(0.5, 0.5)))
    torch.testing.assert_close(dark, x * 0.5)
    vignette = sensor_augment(torch.full((1, 3, 32, 64), 0.5), g(), replace(NONE, vignetting=(0.4, 0.4)))
    assert vignette[0, 0, 16, 32] > vignette[0, 0, 0, 0] and vignette[0, 0, 0, 0] == pytest.approx(0.5 * 0.6, abs=0.02)
    blurred = sensor_augment(x, g(), replace(NONE, blur_prob=1.0))
    assert blurred.std() < x.std()  # a blur lowers the variance of noise
    jpeg = sensor_augment(x, g(), replace(NONE, jpeg_prob=1.0, jpeg_quality=(30.0, 30.0)))
    assert (jpeg - x).abs().mean() > 0.01


def test_the_full_model_stays_in_range_keeps_shape_and_is_reproducible_from_the_generator():
    x = _images()
    a = base_training_augment(x, torch.Generator().manual_seed(3))
    b = base_training_augment(x, torch.Generator().manual_seed(3))
    c = base_training_augment(x, torch.Generator().manual_seed(4))
    assert a.shape == x.shape and a.dtype == x.dtype
    assert a.min() >= 0.0 and a.max() <= 1.0
    torch.testing.assert_close(a, b)
    assert not torch.equal(a, c)
    # per sample: the four images get different draws
    ratio = (a / x.clamp(min=1e-3)).mean(dim=(1, 2, 3))
    assert ratio.std() > 0.01


def test_colour_jitter_is_in_range():
    out = colour_jitter(_images(), torch.Generator().manual_seed(0))
    assert out.min() >= 0 and out.max() <= 1


def test_bad_shape_is_refused():
    with pytest.raises(ValueError, match="B, 3, H, W"):
        sensor_augment(torch.rand(3, 32, 64), torch.Generator())
