"""adaptation/synthetic/textures.py: value noise and band-limited fractal noise."""

from __future__ import annotations

import numpy as np
import pytest

from adaptation.synthetic.textures import Fbm, band_weight, value_noise


def grid(n: int = 64, scale: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.linspace(0.0, scale, n), np.linspace(0.0, scale, n))


def test_value_noise_range_shape_and_determinism() -> None:
    x, y = grid()
    a = value_noise(x, y, seed=3)
    assert a.shape == x.shape and a.dtype == np.float64
    assert a.min() >= -1.0 and a.max() <= 1.0 and a.std() > 0.1
    np.testing.assert_array_equal(a, value_noise(x, y, seed=3))
    b = value_noise(x, y, seed=4)
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.3  # seeds give independent fields


def test_value_noise_is_smooth() -> None:
    """C1 (smoothstep) interpolation: a tiny step changes the value a tiny bit, also across cells."""
    x = np.linspace(0.0, 10.0, 10001)
    v = value_noise(x, np.full_like(x, 0.37), seed=1)
    assert np.abs(np.diff(v)).max() < 5e-3
    second = np.abs(np.diff(v, 2)).max()
    assert second < 1e-4


def test_band_weight_fades_octaves_finer_than_the_pixels() -> None:
    assert band_weight(1.0, 0.25) == pytest.approx(1.0)   # 4 footprints: kept
    assert band_weight(1.0, 0.5) == pytest.approx(0.0)    # 2 footprints: gone
    mid = band_weight(1.0, 1 / 3)
    assert 0.0 < mid < 1.0
    w = band_weight(1.0, np.array([0.1, 0.3, 0.6]))
    assert w[0] == 1.0 and 0 < w[1] < 1 and w[2] == 0.0


def test_fbm_sums_its_octaves_and_drops_the_fine_ones() -> None:
    x, y = grid(32, 4.0)
    coarse_only = Fbm(wavelengths=(2.0,), amplitudes=(0.5,), seed=9)
    both = Fbm(wavelengths=(2.0, 0.05), amplitudes=(0.5, 0.2), seed=9)
    np.testing.assert_array_equal(coarse_only(x, y), 0.5 * value_noise(x / 2.0, y / 2.0, 9))
    # with a 0.1 m footprint the 0.05 m octave is below 2 pixels: it contributes nothing
    np.testing.assert_array_equal(both(x, y, footprint=0.1), coarse_only(x, y, footprint=0.1))
    assert not np.array_equal(both(x, y, footprint=0.0), coarse_only(x, y, footprint=0.0))
    stretched = Fbm(wavelengths=(2.0,), amplitudes=(1.0,), seed=9, anisotropy=(4.0, 1.0))
    np.testing.assert_array_equal(stretched(x, y), value_noise(x / 8.0, y / 2.0, 9))
