"""Clip format: write/read round trip, KITTI and image-folder readers, error cases."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from adaptation.data.clips import ClipError, load_resized, read_clip, write_clip
from models.camera import scale_intrinsics
from adaptation.synthetic import render_clip

# beside the clone (tests/adaptation/data -> the clone is parents[3]), or GFM_KITTI_DIR as the benchmarks take it
KITTI = Path(os.environ.get("GFM_KITTI_DIR")
             or Path(__file__).resolve().parents[3].parent / "shared" / "data" / "kitti-odometry-04")


@pytest.fixture(scope="module")
def frames():
    return render_clip("urban-curbs", 3, seed=2, width=64, height=24)


@pytest.fixture()
def clip_dir(tmp_path, frames):
    return write_clip(tmp_path / "clip", frames, domain="urban-curbs", gamma_range=(-0.1, 5.0),
                      pitch_deg=2.0, roll_deg=0.5, normal_ref=frames[0].normal, timestamps=[0.0, 0.1, 0.2],
                      provenance={"seed": 2})


def _images(n: int, w: int = 20, h: int = 10) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


class TestRoundTrip:
    def test_gfm_clip(self, clip_dir, frames):
        clip = read_clip(clip_dir)
        assert clip.source == "gfm" and len(clip) == 3 and clip.size == (64, 24)
        np.testing.assert_allclose(clip.K, frames[0].K)
        assert clip.camera_height == pytest.approx(frames[0].camera_height)
        np.testing.assert_allclose(clip.poses, np.stack([f.pose for f in frames]))
        np.testing.assert_allclose(clip.timestamps, [0.0, 0.1, 0.2])
        assert clip.gamma_range == (-0.1, 5.0) and clip.domain == "urban-curbs" and clip.provenance == {"seed": 2}
        assert clip.pitch_deg == 2.0 and clip.roll_deg == 0.5
        for i, f in enumerate(frames):
            assert np.array_equal(clip.load_image(i), f.image)  # RGB in, RGB out (PNG is lossless)
            gt = clip.load_ground_truth(i)
            assert np.array_equal(gt.depth, f.depth) and np.array_equal(gt.gamma, f.gamma)
            assert np.array_equal(gt.valid, f.valid) and np.array_equal(gt.height, f.height)
            np.testing.assert_allclose(gt.normal, f.normal)
        assert clip.has_ground_truth

    def test_plain_images_without_gt(self, tmp_path):
        K = np.array([[30.0, 0, 9.5], [0, 30.0, 4.5], [0, 0, 1]])
        d = write_clip(tmp_path / "c", _images(4), K=K, camera_height=1.2)
        clip = read_clip(d)
        assert not clip.has_ground_truth and clip.poses is None and clip.load_ground_truth(0) is None
        assert not list(tmp_path.glob(".c.tmp-*"))

    def test_overwrite(self, clip_dir, frames):
        with pytest.raises(ClipError, match="already exists"):
            write_clip(clip_dir, frames)
        write_clip(clip_dir, frames[:3], overwrite=True, ground_truth=False)
        assert not read_clip(clip_dir).has_ground_truth

    def test_failed_write_leaves_nothing(self, tmp_path):
        with pytest.raises(ClipError, match="K and camera_height"):
            write_clip(tmp_path / "c", _images(3))
        assert list(tmp_path.iterdir()) == []


class TestIntrinsics:
    def test_scale_pixel_centres(self):
        K = np.array([[100.0, 0.0, 63.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]])
        Ks = scale_intrinsics(K, (128, 64), (64, 16))
        # The image centre stays the image centre under cv2.resize's pixel-centre mapping.
        np.testing.assert_allclose(Ks, [[50.0, 0.0, 31.5], [0.0, 20.0, 7.5], [0.0, 0.0, 1.0]])

    def test_load_resized_matches_cv2(self, clip_dir):
        clip = read_clip(clip_dir)
        img, K = load_resized(clip, 1, 32, 12)
        assert img.shape == (12, 32, 3)
        np.testing.assert_array_equal(img, cv2.resize(clip.load_image(1), (32, 12), interpolation=cv2.INTER_AREA))
        np.testing.assert_allclose(K, scale_intrinsics(clip.K, (64, 24), (32, 12)))


class TestFolder:
    def test_folder_needs_calibration(self, tmp_path):
        for i, img in enumerate(_images(3)):
            cv2.imwrite(str(tmp_path / f"{i:03d}.jpg"), img)
        with pytest.raises(ClipError, match="intrinsics"):
            read_clip(tmp_path)
        with pytest.raises(ClipError, match="camera_height"):
            read_clip(tmp_path, intrinsics=(30, 30, 10, 5))
        clip = read_clip(tmp_path, intrinsics=(30, 31, 10, 5), camera_height=1.4)
        assert clip.source == "folder" and clip.K[1, 1] == 31 and clip.load_image(2).shape == (10, 20, 3)


class TestErrors:
    def _folder(self, tmp_path, n=3, sizes=None):
        for i, img in enumerate(_images(n)):
            if sizes and i in sizes:
                img = np.zeros((*sizes[i][::-1], 3), np.uint8)
            cv2.imwrite(str(tmp_path / f"{i:03d}.png"), img)
        return tmp_path

    def test_too_few_frames(self, tmp_path):
        with pytest.raises(ClipError, match="at least 3 frames"):
            read_clip(self._folder(tmp_path, n=2), intrinsics=(30, 30, 10, 5), camera_height=1.0)
        with pytest.raises(ClipError, match="at least 3 frames"):
            write_clip(tmp_path / "c", _images(2), K=np.eye(3), camera_height=1.0)

    def test_mixed_sizes(self, tmp_path):
        with pytest.raises(ClipError, match="mixed image sizes"):
            read_clip(self._folder(tmp_path, sizes={1: (21, 10)}), intrinsics=(30, 30, 10, 5), camera_height=1.0)

    def test_missing_dir(self, tmp_path):
        with pytest.raises(ClipError, match="does not exist"):
            read_clip(tmp_path / "nope")

    def test_corrupt_image(self, tmp_path):
        d = self._folder(tmp_path)
        (d / "001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 8)
        with pytest.raises(ClipError, match="corrupt PNG"):
            read_clip(d, intrinsics=(30, 30, 10, 5), camera_height=1.0)
        (d / "001.png").write_bytes(open(d / "000.png", "rb").read()[:60])  # valid header, truncated data
        clip = read_clip(d, intrinsics=(30, 30, 10, 5), camera_height=1.0)
        with pytest.raises(ClipError, match="cannot decode"):
            clip.load_image(1)

    @pytest.mark.parametrize("bad", [(0, 30, 10, 5), (30, -1, 10, 5), (30, float("nan"), 10, 5), (1, 2, 3)])
    def test_bad_focal(self, tmp_path, bad):
        with pytest.raises(ClipError, match="intrinsics"):
            read_clip(self._folder(tmp_path), intrinsics=bad, camera_height=1.0)

    @pytest.mark.parametrize("h", [0.0, -1.5, float("inf")])
    def test_bad_height(self, tmp_path, h):
        with pytest.raises(ClipError, match="camera_height"):
            read_clip(self._folder(tmp_path), intrinsics=(30, 30, 10, 5), camera_height=h)

    @pytest.mark.parametrize("edit, msg", [
        (lambda m: m["poses"][1][0].__setitem__(3, float("nan")), "non-finite values in pose 1"),
        (lambda m: m.__setitem__("poses", m["poses"][:2]), "expected shape"),
        (lambda m: m["poses"][2][0].__setitem__(0, 3.0), "not a rigid transform"),
        (lambda m: m.__setitem__("timestamps", [0.0, 0.0, 1.0]), "strictly increasing"),
        (lambda m: m.pop("K"), "no intrinsics"),
        (lambda m: m.__setitem__("camera_height", -1.0), "camera_height"),
        (lambda m: m.__setitem__("format", "other/2"), "format"),
        (lambda m: m.__setitem__("width", 63), "images are 64x24"),
        (lambda m: m.__setitem__("K", "abc"), "clip.json K: expected numbers"),
        (lambda m: m.__setitem__("normal_ref", "up"), "normal_ref: expected numbers"),
        (lambda m: m.__setitem__("gamma_range", [1.0]), "gamma_range: expected \\[min, max\\]"),
        (lambda m: m.__setitem__("provenance", [1, 2]), "provenance: expected a JSON object"),
        (lambda m: m.__setitem__("pitch_deg", "down"), "pitch_deg: expected a finite number"),
    ])
    def test_bad_metadata(self, clip_dir, edit, msg):
        meta = json.loads((clip_dir / "clip.json").read_text())
        edit(meta)
        (clip_dir / "clip.json").write_text(json.dumps(meta))
        with pytest.raises(ClipError, match=msg):
            read_clip(clip_dir)

    def test_clip_json_not_an_object(self, clip_dir):
        (clip_dir / "clip.json").write_text("[1, 2]")
        with pytest.raises(ClipError, match="expected a JSON object, got list"):
            read_clip(clip_dir)

    def test_kitti_without_calibration(self, tmp_path):
        (tmp_path / "image_2").mkdir()
        self._folder(tmp_path / "image_2")
        with pytest.raises(ClipError, match="calib.txt is missing"):
            read_clip(tmp_path)
        (tmp_path / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
        with pytest.raises(ClipError, match="no 'P2:' line"):
            read_clip(tmp_path)

    def test_clip_error_is_value_error(self):
        assert issubclass(ClipError, ValueError)


@pytest.mark.skipif(not KITTI.is_dir(), reason="KITTI odometry 04 sample not present")
class TestKitti:
    def test_reads_sequence(self):
        clip = read_clip(KITTI)
        assert clip.source == "kitti" and len(clip) == 51 and clip.size == (1226, 370)
        np.testing.assert_allclose(clip.K, [[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
        assert clip.camera_height == 1.65
        assert clip.poses.shape == (51, 4, 4) and np.all(np.isfinite(clip.poses))
        step = np.linalg.norm(np.diff(clip.poses[:, :3, 3], axis=0), axis=1)
        assert 1.0 < step.mean() < 1.8  # ~1.4 m per frame
        assert clip.timestamps.shape == (51,) and np.all(np.diff(clip.timestamps) > 0)
        assert clip.load_image(0).shape == (370, 1226, 3)

    def test_lidar_depth(self):
        clip = read_clip(KITTI, camera_height=1.7)
        assert clip.camera_height == 1.7 and clip.has_ground_truth
        gt = clip.load_ground_truth(0)
        assert gt.gamma is None and 0.03 < gt.valid.mean() < 0.06
        d = gt.depth[gt.valid]
        assert d.min() > 1.0 and d.max() <= 81.0 and np.all(gt.depth[~gt.valid] == 0)

    def test_copy_without_poses(self, tmp_path):
        dst = tmp_path / "k"
        (dst / "image_2").mkdir(parents=True)
        for name in ("000000.png", "000001.png", "000002.png"):
            shutil.copy(KITTI / "image_2" / name, dst / "image_2" / name)
        shutil.copy(KITTI / "calib.txt", dst / "calib.txt")
        clip = read_clip(dst)
        assert clip.poses is None and clip.timestamps is None and not clip.has_ground_truth


def test_frames_slices_every_per_frame_field_together(tmp_path) -> None:
    from adaptation.synthetic.domains import render_clip

    write_clip(tmp_path / "c", render_clip("kitti-like", 6, seed=1, width=64, height=32))
    clip = read_clip(tmp_path / "c")
    part = clip.frames(2, 6)
    assert len(part) == 4 and part.frame_paths[0] == clip.frame_paths[2]
    assert np.array_equal(part.poses, clip.poses[2:6]) and part.gt_paths[-1] == clip.gt_paths[5]
    with pytest.raises(ClipError, match="at least 3 frames"):
        clip.frames(4, 6)
