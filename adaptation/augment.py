"""Photometric and sensor augmentation for supervised base training (sim-to-real).

The synthetic renderer draws clean, linear, noise-free images; a real camera adds exposure
and white-balance error, a tone curve, lens vignetting, defocus, sensor noise and JPEG
artefacts. :func:`base_training_augment` draws all of them per sample from the training
loop's generator (so a resumed run draws the same), through kornia's blur and differentiable
JPEG. None of them moves a pixel, so the geometric ground truth stays exact (lens
distortion would not: it is left out).

Images are ``(B, 3, H, W)`` float in [0, 1]; H and W multiples of 16 (JPEG blocks).
"""

from __future__ import annotations

from dataclasses import dataclass

import kornia
import torch


@dataclass(frozen=True)
class SensorAugmentConfig:
    """Ranges of the sensor model, drawn per sample (uniformly; the exposure gain log-uniformly).
    Applied in that order: exposure and white balance, the tone curve, vignetting, defocus,
    noise, JPEG (noise after the tone curve: a simplification).

    Attributes:
        exposure: gain range (an over/under-exposed frame).
        tone_gamma: exponent range of the tone curve ``x ** g``.
        white_balance: per-channel gain range.
        vignetting: strength ``k`` of the ``1 - k r^2`` fall-off (r = 1 in the corners).
        blur_prob, blur_sigma: chance of a Gaussian defocus and its sigma, pixels.
        read_noise, shot_noise: sigma of the additive noise and of the signal-dependent
            noise ``sqrt(x) * sigma``.
        jpeg_prob, jpeg_quality: chance of JPEG compression and its quality range.
    """

    exposure: tuple[float, float] = (0.6, 1.6)
    tone_gamma: tuple[float, float] = (0.8, 1.25)
    white_balance: tuple[float, float] = (0.88, 1.12)
    vignetting: tuple[float, float] = (0.0, 0.4)
    blur_prob: float = 0.4
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    read_noise: tuple[float, float] = (0.0, 0.02)
    shot_noise: tuple[float, float] = (0.0, 0.03)
    jpeg_prob: float = 0.5
    jpeg_quality: tuple[float, float] = (30.0, 95.0)


def _uniform(shape: tuple[int, ...], bounds: tuple[float, float], generator: torch.Generator) -> torch.Tensor:
    lo, hi = bounds
    return lo + (hi - lo) * torch.rand(shape, generator=generator)


def colour_jitter(images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Monodepth2-style photometric augmentation of ``(B, 3, H, W)`` images in [0, 1]:
    brightness, contrast and saturation factors in [0.8, 1.2], per sample."""
    b = images.shape[0]

    def factor() -> torch.Tensor:
        return (0.8 + 0.4 * torch.rand(b, 1, 1, 1, generator=generator)).to(images)

    out = images * factor()
    mean = out.mean(dim=(1, 2, 3), keepdim=True)
    out = (out - mean) * factor() + mean
    grey = out.mean(dim=1, keepdim=True)
    out = (out - grey) * factor() + grey
    return out.clamp(0.0, 1.0)


def sensor_augment(images: torch.Tensor, generator: torch.Generator,
                   cfg: SensorAugmentConfig = SensorAugmentConfig()) -> torch.Tensor:
    """Apply the sensor model of ``cfg`` to ``(B, 3, H, W)`` images in [0, 1], per sample."""
    if images.dim() != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
    b, _, h, w = images.shape
    dev = images.device
    out = images.float()

    def draw(shape: tuple[int, ...], bounds: tuple[float, float]) -> torch.Tensor:
        # drawn on the generator's device (the CPU), used on the images' own
        return _uniform(shape, bounds, generator).to(dev)

    lo, hi = torch.log(torch.tensor(cfg.exposure))
    gain = torch.exp(lo + (hi - lo) * torch.rand((b, 1, 1, 1), generator=generator)).to(dev)
    balance = draw((b, 3, 1, 1), cfg.white_balance)
    out = (out * gain * balance).clamp(0.0, 1.0) ** draw((b, 1, 1, 1), cfg.tone_gamma)
    ys = torch.linspace(-1.0, 1.0, h, device=dev).view(1, 1, h, 1) * (h / max(h, w))
    xs = torch.linspace(-1.0, 1.0, w, device=dev).view(1, 1, 1, w) * (w / max(h, w))
    r2 = (xs**2 + ys**2) / (1.0 + (min(h, w) / max(h, w)) ** 2)
    out = out * (1.0 - draw((b, 1, 1, 1), cfg.vignetting) * r2)
    blur = (torch.rand(b, generator=generator) < cfg.blur_prob).to(dev)
    sigma = draw((b,), cfg.blur_sigma)
    if blur.any():
        s = sigma[blur].view(-1, 1).expand(-1, 2)
        out[blur] = kornia.filters.gaussian_blur2d(out[blur], (7, 7), s)
    read = draw((b, 1, 1, 1), cfg.read_noise)
    shot = draw((b, 1, 1, 1), cfg.shot_noise)
    noise = torch.randn(out.shape, generator=generator).to(dev)
    out = (out + noise * torch.sqrt(read**2 + shot**2 * out.clamp(min=0.0))).clamp(0.0, 1.0)
    jpeg = (torch.rand(b, generator=generator) < cfg.jpeg_prob).to(dev)
    quality = draw((b,), cfg.jpeg_quality)
    if jpeg.any():
        out[jpeg] = kornia.enhance.jpeg_codec_differentiable(out[jpeg], quality[jpeg])
    return out.clamp(0.0, 1.0).to(images.dtype)


def base_training_augment(images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """What supervised base training sees: colour jitter, then the sensor model."""
    return sensor_augment(colour_jitter(images, generator), generator)
