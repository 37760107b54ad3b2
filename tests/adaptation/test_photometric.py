"""adaptation/photometric.py: SSIM + L1 photometric error, per-pixel minimum, auto-mask."""

from __future__ import annotations

import pytest
import torch

from adaptation.photometric import INVALID_ERROR, SSIM_C1, automask, min_over_sources, photometric_error, ssim_error
from models.checks import GeometryInputError

H, W = 32, 48
DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_photometric_error_exactly_zero_for_identical_images(dtype: torch.dtype) -> None:
    a = torch.rand(2, 3, H, W, dtype=dtype)
    err = photometric_error(a, a.clone())
    assert err.shape == (2, 1, H, W)
    assert (err == 0).all()


def test_photometric_error_positive_and_bounded() -> None:
    a, b = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    err = photometric_error(a, b)
    assert (err > 0).float().mean() > 0.99 and (err <= 1).all()
    s = ssim_error(a, b)
    assert s.shape == (2, 3, H, W) and (s >= 0).all() and (s <= 1).all()
    torch.testing.assert_close(photometric_error(a, b, alpha=0.0), (a - b).abs().mean(1, keepdim=True))


def test_photometric_error_rejects_mismatched_shapes() -> None:
    with pytest.raises(GeometryInputError, match="shapes differ"):
        photometric_error(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 9))
    with pytest.raises(GeometryInputError, match="floating-point"):
        photometric_error(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), torch.zeros(1, 3, 8, 8, dtype=torch.uint8))


def test_min_over_sources_skips_invalid_samples() -> None:
    e0, e1 = torch.full((1, 1, 2, 2), 0.2), torch.full((1, 1, 2, 2), 0.5)
    v0 = torch.tensor([[[[True, False], [False, False]]]])
    v1 = torch.tensor([[[[True, True], [False, False]]]])
    out = min_over_sources([e0, e1], [v0, v1])
    torch.testing.assert_close(out, torch.tensor([[[[0.2, 0.5], [INVALID_ERROR, INVALID_ERROR]]]]))


def test_automask_drops_pixels_the_identity_explains() -> None:
    reproj = torch.tensor([[[[0.1, 0.3]]]])
    identity = [torch.tensor([[[[0.2, 0.2]]]]), torch.tensor([[[[0.5, 0.25]]]])]
    assert automask(reproj, identity).tolist() == [[[[True, False]]]]
    # static scene: identity error 0 everywhere, ties broken by the noise, about half kept at most
    zeros = torch.zeros(1, 1, 64, 64)
    kept = automask(zeros, [zeros], generator=torch.Generator().manual_seed(0)).float().mean()
    assert 0.3 < kept < 0.7


def test_ssim_error_is_symmetric_and_sees_structure_not_just_brightness() -> None:
    gen = torch.Generator().manual_seed(1)
    a = torch.rand(1, 3, H, W, generator=gen)
    b = torch.rand(1, 3, H, W, generator=gen)
    torch.testing.assert_close(ssim_error(a, b), ssim_error(b, a))
    # a uniform brightness shift keeps the structure: far lower SSIM error than another texture
    shifted = (0.8 * a + 0.1).clamp(0, 1)
    assert ssim_error(a, shifted).mean() < 0.25 * ssim_error(a, b).mean()
    # constant images: only the luminance term, exactly Monodepth2's constants
    c1, c2 = (torch.full((1, 1, 4, 4), v, dtype=torch.float64) for v in (0.2, 0.6))
    expected = (1 - (2 * 0.2 * 0.6 + SSIM_C1) / (0.2**2 + 0.6**2 + SSIM_C1)) / 2
    torch.testing.assert_close(ssim_error(c1, c2), torch.full((1, 1, 4, 4), expected, dtype=torch.float64))


def test_min_over_sources_without_masks_and_alpha_one_is_ssim_only() -> None:
    e = [torch.tensor([[[[0.3, 0.1]]]]), torch.tensor([[[[0.2, 0.4]]]])]
    torch.testing.assert_close(min_over_sources(e), torch.tensor([[[[0.2, 0.1]]]]))
    a, b = torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)
    torch.testing.assert_close(photometric_error(a, b, alpha=1.0), ssim_error(a, b).mean(1, keepdim=True))
