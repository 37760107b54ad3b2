"""The render cache: a clip on disk is reused only when the same code, domain, seed, size and
length made it; anything else is rendered again (a stale render once gave a benchmark the
world of an older queued-traffic domain)."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from adaptation.data.clips import read_clip
from adaptation.synthetic.domains import cached_domain_clip, code_digest, get_domain, render_fingerprint

ARGS = ("kitti-like", 3, 5)  # domain, frames, seed
SIZE = (64, 32)


def _meta(path: Path) -> dict:
    return json.loads((path / "clip.json").read_text())


def test_a_current_render_is_reused_and_a_stale_one_is_replaced(tmp_path: Path) -> None:
    path = cached_domain_clip(tmp_path / "c", *ARGS, *SIZE)
    assert _meta(path)["provenance"]["render_fingerprint"] == render_fingerprint("kitti-like")
    first = read_clip(path).load_image(1)
    stamp = (path / "clip.json").stat().st_mtime_ns
    assert cached_domain_clip(path, *ARGS, *SIZE) == path
    assert (path / "clip.json").stat().st_mtime_ns == stamp  # reused, not rendered again

    meta = _meta(path)
    meta["provenance"]["render_fingerprint"] = "0" * 16  # as if older code had rendered it
    (path / "clip.json").write_text(json.dumps(meta))
    cached_domain_clip(path, *ARGS, *SIZE)
    assert _meta(path)["provenance"]["render_fingerprint"] == render_fingerprint("kitti-like")
    np.testing.assert_array_equal(read_clip(path).load_image(1), first)  # the same world, rendered again

    cached_domain_clip(path, "kitti-like", 4, 5, *SIZE)  # another length: rendered again
    assert _meta(path)["n_frames"] == 4


def test_the_fingerprint_follows_the_domain(tmp_path: Path) -> None:
    dom = get_domain("queued-traffic")
    edited = replace(dom, camera=replace(dom.camera, speed=dom.camera.speed * 2))
    assert render_fingerprint(dom) != render_fingerprint(edited)
    assert render_fingerprint(dom) == render_fingerprint("queued-traffic")
    path = cached_domain_clip(tmp_path / "q", dom, 3, 1, *SIZE)
    cached_domain_clip(path, edited, 3, 1, *SIZE)
    assert _meta(path)["provenance"]["render_fingerprint"] == render_fingerprint(edited)


def test_the_code_digest_ignores_what_cannot_change_a_render() -> None:
    source = '"""A module."""\n__all__ = ["f", "g"]\n\n\ndef f(x):\n    """Twice x."""\n    return 2 * x  # double\n'
    reworded = ('"""The module, reworded."""\n__all__ = ["g", "f"]\n\n\ndef f(x):\n    """x, doubled."""\n\n'
                '    return 2 * x\n')
    assert code_digest(source) == code_digest(reworded)
    assert code_digest(source) != code_digest(source.replace("2 * x", "3 * x"))
    assert code_digest('def f():\n    """Only a docstring."""\n') != code_digest("def f():\n    return None\n")
