"""Tests for models/geometry.py: METHOD.md identities, convention pins, guards, gradcheck."""

from __future__ import annotations

import math

import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from kornia.geometry.depth import depth_to_3d_v2

from models import geometry as G
from models.checks import GeometryInputError

DTYPES = [torch.float64, torch.float32]
# Per-dtype tolerances, in one place: pixel error for projections, relative error for depth.
TOL = {
    torch.float64: {"px": 1e-8, "rel": 1e-10, "abs": 1e-10},
    torch.float32: {"px": 1e-3, "rel": 1e-4, "abs": 1e-5},
}

H, W = 24, 40  # H != W on purpose
FX, FY, CX, CY = 110.0, 95.0, 21.3, 10.7  # fx != fy, cx != cy


def intrinsics(batch: int = 1, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    K = torch.tensor([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]], dtype=dtype)
    return K.expand(batch, 3, 3).clone()


def level_normal(batch: int = 1, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.tensor([[0.0, -1.0, 0.0]], dtype=dtype).expand(batch, 3).clone()


class RandomScene:
    """Random camera configurations: normal near 'up', height, small pose, z-depths."""

    def __init__(self, batch: int, dtype: torch.dtype, seed: int = 0) -> None:
        gen = torch.Generator().manual_seed(seed)

        def rand(*shape: int) -> torch.Tensor:
            return torch.rand(*shape, generator=gen, dtype=torch.float64)

        tilt = (rand(batch, 3) - 0.5) * 0.4
        self.normal = torch.nn.functional.normalize(torch.tensor([0.0, -1.0, 0.0]) + tilt, dim=-1)
        self.height = 1.0 + rand(batch)
        self.R = axis_angle_to_rotation_matrix((rand(batch, 3) - 0.5) * 0.1)
        self.t = (rand(batch, 3) - 0.5) * torch.tensor([0.6, 0.3, 3.0])
        self.K = intrinsics(batch)
        self.depth = 2.0 + 40.0 * rand(batch, 1, H, W)
        for name in ("normal", "height", "R", "t", "K", "depth"):
            setattr(self, name, getattr(self, name).to(dtype))

    def points(self) -> torch.Tensor:
        return G.backproject(self.depth, self.K)

    def source_pixels(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground truth ``proj(K (R P + t))`` and the source z-depth."""
        P_s = torch.einsum("bij,bjhw->bihw", self.R, points) + self.t.view(-1, 3, 1, 1)
        return G.project_points(P_s, self.K), P_s[:, 2:3]


apply_h = G.transform_pixels


# --------------------------------------------------------------------------- identities


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("batch", [1, 4])
def test_identity1_depth_from_gamma_recovers_depth(dtype: torch.dtype, batch: int) -> None:
    s = RandomScene(batch, dtype, seed=batch)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    out = G.depth_from_gamma(gamma, s.K, s.normal, s.height)
    assert out.valid.all()
    assert out.depth.dtype == dtype
    torch.testing.assert_close(out.depth, s.depth, rtol=TOL[dtype]["rel"] * 10, atol=TOL[dtype]["abs"] * 100)


@pytest.mark.parametrize("dtype", DTYPES)
def test_identity2_homography_maps_road_points(dtype: torch.dtype) -> None:
    s = RandomScene(6, dtype, seed=2)
    road = G.depth_from_gamma(torch.zeros(6, 1, H, W, dtype=dtype), s.K, s.normal, s.height, max_depth=200.0)
    truth, z_s = s.source_pixels(G.backproject(road.depth, s.K))
    Hm = G.road_homography(s.K, s.K, s.R, s.t, s.normal, s.height)
    grid = G.pixel_grid(H, W, dtype=dtype)[:, :2].expand(6, -1, -1, -1)
    ok = (road.valid & (z_s > 0.5)).expand(-1, 2, -1, -1)
    assert ok.float().mean() > 0.2
    err = (apply_h(Hm, grid) - truth)[ok].abs().max()
    assert err < TOL[dtype]["px"], float(err)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seed", range(5))
def test_identity3_parallax_flow_matches_projection(dtype: torch.dtype, seed: int) -> None:
    s = RandomScene(8, dtype, seed=10 + seed)
    points = s.points()
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    truth, z_s = s.source_pixels(points)
    Hm = G.road_homography(s.K, s.K, s.R, s.t, s.normal, s.height)
    flow = G.residual_parallax_flow(gamma, s.K, s.R, s.t, s.normal, s.height)
    grid = G.pixel_grid(H, W, dtype=dtype)[:, :2]
    pred = apply_h(Hm, grid + flow)
    # well-conditioned pixels for the float32 comparison: in front of the source, |1 - a| not tiny
    centre = -(s.R.transpose(1, 2) @ s.t.unsqueeze(-1)).squeeze(-1)
    h_s = s.height + (s.normal * centre).sum(-1)
    one_minus_a = 1 - gamma * centre[:, 2].view(-1, 1, 1, 1) / h_s.view(-1, 1, 1, 1)
    ok = ((z_s > 0.5) & (one_minus_a.abs() > 0.05)).expand(-1, 2, -1, -1)
    assert ok.float().mean() > 0.9
    err = (pred - truth)[ok].abs().max()
    assert err < TOL[dtype]["px"], float(err)


@pytest.mark.parametrize("dtype", DTYPES)
def test_parallax_flow_equals_literal_method_formula(dtype: torch.dtype) -> None:
    """The homogeneous implementation equals ``a / (1 - a) (p - e_t)`` where C_s,z is not small."""
    s = RandomScene(4, dtype, seed=3)
    s.t[:, 2] = torch.tensor([-1.0, 1.2, -0.7, 2.0], dtype=dtype)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    flow = G.residual_parallax_flow(gamma, s.K, s.R, s.t, s.normal, s.height)
    centre = -(s.R.transpose(1, 2) @ s.t.unsqueeze(-1)).squeeze(-1)
    h_s = s.height + (s.normal * centre).sum(-1)
    e = (s.K @ centre.unsqueeze(-1)).squeeze(-1)
    e_t = (e[:, :2] / e[:, 2:]).view(-1, 2, 1, 1)
    T_z = centre[:, 2] * s.height / h_s
    a = gamma * (T_z / s.height).view(-1, 1, 1, 1)
    ok = ((1 - a).abs() > 0.05).expand(-1, 2, -1, -1)
    literal = a / (1 - a) * (G.pixel_grid(H, W, dtype=dtype)[:, :2] - e_t)
    torch.testing.assert_close(flow[ok], literal[ok], rtol=TOL[dtype]["rel"] * 1e3, atol=TOL[dtype]["px"])


# --------------------------------------------------------------------------- convention pins


def test_pixel_rays_pin_asymmetric_intrinsics() -> None:
    rays = G.pixel_rays(intrinsics(), H, W)
    assert rays.shape == (1, 3, H, W)
    u, v = 3, 17
    expected = torch.tensor([(u - CX) / FX, (v - CY) / FY, 1.0], dtype=torch.float64)
    torch.testing.assert_close(rays[0, :, v, u], expected)
    assert (rays[:, 2] == 1).all()


def test_depth_from_gamma_pin_level_camera() -> None:
    h_c = 1.65
    out = G.depth_from_gamma(torch.zeros(1, 1, H, W, dtype=torch.float64), intrinsics(), level_normal(),
                             torch.tensor([h_c], dtype=torch.float64))
    v = 20  # below the horizon row cy = 10.7
    torch.testing.assert_close(out.depth[0, 0, v, 5], torch.tensor(h_c * FY / (v - CY), dtype=torch.float64))
    # at and above the horizon: masked and clamped, never inf
    assert not out.valid[0, 0, :11].any() and out.valid[0, 0, 11:].all()
    assert (out.depth[0, 0, :11] == G.DEFAULT_MAX_DEPTH).all()


def test_depth_from_gamma_object_above_road() -> None:
    """A point 0.5 m above the road at 10 m depth: gamma = 0.05, depth recovered as 10."""
    h_c, d, h = 1.5, 10.0, 0.5
    v = CY + FY * (h_c - h) / d  # y = h_c - h, since n = [0, -1, 0] gives h = -y + h_c
    K = intrinsics()
    K[0, 1, 2] = CY - (v - round(v))  # shift cy so that the point sits on an integer row
    row = round(v)
    gamma = torch.full((1, 1, H, W), h / d, dtype=torch.float64)
    out = G.depth_from_gamma(gamma, K, level_normal(), torch.tensor([h_c], dtype=torch.float64))
    torch.testing.assert_close(out.depth[0, 0, row, 0], torch.tensor(d, dtype=torch.float64))
    torch.testing.assert_close(G.height_from_gamma(gamma, out.depth)[0, 0, row, 0], torch.tensor(h, dtype=torch.float64))


def test_camera_height_rescales_depth_not_gamma() -> None:
    s = RandomScene(2, torch.float64, seed=5)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    d1 = G.depth_from_gamma(gamma, s.K, s.normal, s.height).depth
    d2 = G.depth_from_gamma(gamma, s.K, s.normal, 2 * s.height, max_depth=1e4).depth
    torch.testing.assert_close(d2, 2 * d1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_depth_from_gamma_never_inf_or_nan(dtype: torch.dtype) -> None:
    K, n = intrinsics(1, dtype), level_normal(1, dtype)
    rays_dot = -(G.pixel_rays(K, H, W)[:, 1:2])  # n . r
    gamma = torch.cat([
        torch.zeros(1, 1, H, W, dtype=dtype),       # sky rows above the horizon
        rays_dot,                                    # denominator exactly 0 everywhere
        torch.full((1, 1, H, W), -50.0, dtype=dtype),  # far below the road: behind the camera
        torch.full((1, 1, H, W), float("nan"), dtype=dtype),
    ])
    gamma.requires_grad_(True)
    out = G.depth_from_gamma(gamma, K.expand(4, 3, 3), n.expand(4, 3), torch.full((4,), 1.5, dtype=dtype))
    assert torch.isfinite(out.depth).all()
    assert not out.valid[1:].any()
    assert (out.depth <= G.DEFAULT_MAX_DEPTH).all() and (out.depth > 0).all()
    out.depth[:3].sum().backward()
    assert torch.isfinite(gamma.grad[:3]).all()


def test_gamma_from_depth_is_zero_on_the_road() -> None:
    s = RandomScene(3, torch.float64, seed=4)
    road = G.depth_from_gamma(torch.zeros(3, 1, H, W, dtype=torch.float64), s.K, s.normal, s.height)
    gamma = G.gamma_from_depth(road.depth, s.K, s.normal, s.height)
    assert gamma[road.valid].abs().max() < 1e-12


def test_backproject_matches_kornia() -> None:
    s = RandomScene(2, torch.float64, seed=6)
    ours = G.backproject(s.depth, s.K)
    theirs = depth_to_3d_v2(s.depth[:, 0], s.K).permute(0, 3, 1, 2)
    torch.testing.assert_close(ours, theirs)


def test_road_homography_pin_forward_motion() -> None:
    """Source camera 1 m ahead (t = [0, 0, -1]): a road pixel maps as computed by hand."""
    h_c, u, v = 1.5, 30.0, 20.0
    Hm = G.road_homography(intrinsics(), intrinsics(), torch.eye(3, dtype=torch.float64)[None],
                           torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64), level_normal(),
                           torch.tensor([h_c], dtype=torch.float64))
    d = h_c * FY / (v - CY)
    X = (u - CX) * d / FX
    expected = torch.tensor([CX + FX * X / (d - 1), CY + FY * h_c / (d - 1)], dtype=torch.float64)
    q = Hm[0] @ torch.tensor([u, v, 1.0], dtype=torch.float64)
    torch.testing.assert_close(q[:2] / q[2], expected)


def test_residual_flow_sign_forward_motion() -> None:
    """Next frame as source, forward motion: points above the road move away from the epipole."""
    h_c, gamma0 = 1.5, 0.1
    gamma = torch.full((1, 1, H, W), gamma0, dtype=torch.float64)
    flow = G.residual_parallax_flow(gamma, intrinsics(), torch.eye(3, dtype=torch.float64)[None],
                                    torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64), level_normal(),
                                    torch.tensor([h_c], dtype=torch.float64))
    a = gamma0 * 1.0 / h_c  # C_s = [0, 0, 1], h_s = h_c, T_z = 1
    u, v = 35, 20
    expected = a / (1 - a) * torch.tensor([u - CX, v - CY], dtype=torch.float64)
    torch.testing.assert_close(flow[0, :, v, u], expected)
    assert expected[0] > 0 and expected[1] > 0  # away from e_t = (cx, cy)


def test_residual_flow_sideways_motion_is_finite_and_exact() -> None:
    """Pure lateral motion (C_s,z = 0, epipole at infinity): no division by C_s,z."""
    s = RandomScene(2, torch.float64, seed=7)
    s.R = torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone()
    s.t = torch.tensor([[0.5, 0.0, 0.0], [-0.3, 0.0, 0.0]], dtype=torch.float64)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    flow = G.residual_parallax_flow(gamma, s.K, s.R, s.t, s.normal, s.height)
    truth, _ = s.source_pixels(s.points())
    Hm = G.road_homography(s.K, s.K, s.R, s.t, s.normal, s.height)
    pred = apply_h(Hm, G.pixel_grid(H, W, dtype=torch.float64)[:, :2] + flow)
    assert (pred - truth).abs().max() < TOL[torch.float64]["px"]


def test_residual_flow_guard_singular_denominator() -> None:
    """1 - a = 0 exactly gives a huge but finite flow."""
    h_c = 1.5
    gamma = torch.full((1, 1, H, W), h_c, dtype=torch.float64)  # a = gamma * T_z / h_c = 1
    flow = G.residual_parallax_flow(gamma, intrinsics(), torch.eye(3, dtype=torch.float64)[None],
                                    torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64), level_normal(),
                                    torch.tensor([h_c], dtype=torch.float64))
    assert torch.isfinite(flow).all() and flow.abs().max() > 1e5


@pytest.mark.parametrize("dtype", DTYPES)
def test_depth_parallax_is_the_distance_to_the_point_at_infinity(dtype: torch.dtype) -> None:
    """Against the projections computed directly: where the point lands and where the point
    at infinity on its ray lands (rotation only), for random poses and depths."""
    s = RandomScene(3, dtype, seed=11)
    truth, z_s = s.source_pixels(s.points())
    rays = torch.einsum("bij,bjhw->bihw", s.R, G.pixel_rays(s.K, H, W))
    at_infinity = G.project_points(rays, s.K)
    parallax = G.depth_parallax(s.depth, s.K, s.R, s.t)
    assert parallax.shape == (3, 1, H, W)
    seen = z_s > 1e-3
    expected = (truth - at_infinity).norm(dim=1, keepdim=True)
    assert (parallax[seen] - expected[seen]).abs().max() < 10 * TOL[dtype]["px"]
    assert torch.isinf(parallax[~seen]).all()


def test_depth_parallax_closed_forms() -> None:
    """Sideways: ``f_x b / d`` at every pixel; forward by ``t_z``: the pixel's offset from the
    principal point times ``t_z / (d - t_z)``; no translation: 0; behind the source: inf."""
    K, eye = intrinsics(), torch.eye(3, dtype=torch.float64)[None]
    depth = 2.0 + 30.0 * torch.rand(1, 1, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    sideways = G.depth_parallax(depth, K, eye, torch.tensor([[-0.4, 0.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(sideways, FX * 0.4 / depth, rtol=1e-12, atol=1e-12)
    forward = G.depth_parallax(depth, K, eye, torch.tensor([[0.0, 0.0, -1.5]], dtype=torch.float64))
    grid = G.pixel_grid(H, W, dtype=torch.float64)[:, :2] - torch.tensor([CX, CY], dtype=torch.float64).view(1, 2, 1, 1)
    torch.testing.assert_close(forward, grid.norm(dim=1, keepdim=True) * 1.5 / (depth - 1.5), rtol=1e-10, atol=1e-10)
    rotation = axis_angle_to_rotation_matrix(torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64))
    assert G.depth_parallax(depth, K, rotation, torch.zeros(1, 3, dtype=torch.float64)).abs().max() < 1e-10
    behind = G.depth_parallax(torch.full((1, 1, H, W), 1.0, dtype=torch.float64), K, eye,
                              torch.tensor([[0.0, 0.0, -2.0]], dtype=torch.float64))
    assert torch.isinf(behind).all()


def test_relative_pose_pin_and_inverse() -> None:
    T_w_tgt = torch.eye(4, dtype=torch.float64)[None]
    T_w_src = torch.eye(4, dtype=torch.float64)[None].clone()
    T_w_src[0, 2, 3] = 1.0  # source camera 1 m ahead along the target's z
    R, t = G.relative_pose(T_w_tgt, T_w_src)
    torch.testing.assert_close(R, torch.eye(3, dtype=torch.float64)[None])
    torch.testing.assert_close(t, torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64))
    # random poses: P_s = R P_t + t agrees with the world round trip
    gen = torch.Generator().manual_seed(0)
    poses = []
    for _ in range(2):
        T = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
        T[:, :3, :3] = axis_angle_to_rotation_matrix(torch.rand(3, 3, generator=gen, dtype=torch.float64))
        T[:, :3, 3] = torch.rand(3, 3, generator=gen, dtype=torch.float64)
        poses.append(T)
    R, t = G.relative_pose(*poses)
    P_t = torch.rand(3, 3, generator=gen, dtype=torch.float64)
    P_w = (poses[0][:, :3, :3] @ P_t.unsqueeze(-1)).squeeze(-1) + poses[0][:, :3, 3]
    P_s = (torch.linalg.inv(poses[1]) @ torch.cat([P_w, torch.ones(3, 1, dtype=torch.float64)], 1).unsqueeze(-1))
    torch.testing.assert_close((R @ P_t.unsqueeze(-1)).squeeze(-1) + t, P_s[:, :3, 0])


def test_pose_vec_to_matrix_pin() -> None:
    angle = 0.2
    R, t = G.pose_vec_to_matrix(torch.tensor([[0.0, angle, 0.0]]), torch.tensor([[1.0, 2.0, 3.0]]))
    c, s = math.cos(angle), math.sin(angle)
    torch.testing.assert_close(R[0], torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]))
    torch.testing.assert_close(t, torch.tensor([[1.0, 2.0, 3.0]]))


@pytest.mark.parametrize(
    ("pitch", "roll", "expected"),
    [
        (0.0, 0.0, [0.0, -1.0, 0.0]),
        (90.0, 0.0, [0.0, 0.0, -1.0]),
        (0.0, 90.0, [-1.0, 0.0, 0.0]),
        (17.0, 0.0, [0.0, -math.cos(math.radians(17)), -math.sin(math.radians(17))]),
    ],
)
def test_normal_from_pitch_roll_pins(pitch: float, roll: float, expected: list[float]) -> None:
    n = G.normal_from_pitch_roll(pitch, roll, dtype=torch.float64)
    torch.testing.assert_close(n, torch.tensor([expected], dtype=torch.float64))


def test_normal_from_pitch_roll_rsrd_and_batch() -> None:
    n = G.normal_from_pitch_roll(torch.tensor([17.0, 5.0, -3.0]), torch.tensor([0.0, 2.0, -4.0]))
    assert n.shape == (3, 3)
    torch.testing.assert_close(n.norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(n[0], torch.tensor([0.0, -0.95, -0.29]), atol=0.01, rtol=0)


def test_normal_from_pitch_matches_rendered_road() -> None:
    """A camera pitched down by theta sees the road with normal [0, -cos, -sin] (local normals agree)."""
    theta = math.radians(10.0)
    n = G.normal_from_pitch_roll(10.0, dtype=torch.float64)
    road = G.depth_from_gamma(torch.zeros(1, 1, H, W, dtype=torch.float64), intrinsics(), n,
                              torch.tensor([1.5], dtype=torch.float64))
    normals = G.local_normals(road.depth, intrinsics(), up=n)
    interior = normals[0, :, 16:-2, 2:-2]
    expected = torch.tensor([0.0, -math.cos(theta), -math.sin(theta)], dtype=torch.float64).view(3, 1, 1)
    torch.testing.assert_close(interior, expected.expand_as(interior), atol=1e-9, rtol=0)


def test_local_normals_orientation_and_wall() -> None:
    road = G.depth_from_gamma(torch.zeros(1, 1, H, W, dtype=torch.float64), intrinsics(), level_normal(),
                              torch.tensor([1.5], dtype=torch.float64))
    raw = G.local_normals(road.depth, intrinsics())
    torch.testing.assert_close(raw[0, :, 18, 10], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))  # dx x dy: down
    up = G.local_normals(road.depth, intrinsics(), up=level_normal())
    torch.testing.assert_close(up[0, :, 18, 10], torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64))
    wall = G.local_normals(torch.full((1, 1, H, W), 4.0, dtype=torch.float64), intrinsics(), spacing=2)
    torch.testing.assert_close(wall[0, :, 10, 10], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    assert (wall[0, :, 0] == 0).all()  # degenerate reflected stencil on the border


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("batch", [1, 3])
def test_shapes_and_dtypes(dtype: torch.dtype, batch: int) -> None:
    s = RandomScene(batch, dtype)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)
    outputs = [
        G.pixel_rays(s.K, H, W),
        G.depth_from_gamma(gamma, s.K, s.normal, s.height).depth,
        G.backproject(s.depth, s.K),
        G.local_normals(s.depth, s.K),
        G.road_homography(s.K, s.K, s.R, s.t, s.normal, s.height),
        G.residual_parallax_flow(gamma, s.K, s.R, s.t, s.normal, s.height),
        *G.pose_vec_to_matrix(torch.zeros(batch, 3, dtype=dtype), s.t),
        *G.relative_pose(torch.eye(4, dtype=dtype).expand(batch, 4, 4), torch.eye(4, dtype=dtype).expand(batch, 4, 4)),
    ]
    shapes = [(3, H, W), (1, H, W), (3, H, W), (3, H, W), (3, 3), (2, H, W), (3, 3), (3,), (3, 3), (3,)]
    for out, shape in zip(outputs, shapes):
        assert out.shape == (batch, *shape) and out.dtype == dtype


# --------------------------------------------------------------------------- gradcheck


def _k_from_params(p: torch.Tensor) -> torch.Tensor:
    """``(1, 3, 3)`` intrinsics from ``[fx, fy, cx, cy]``, so gradcheck never perturbs the bottom row."""
    zero, one = torch.zeros_like(p[0]), torch.ones_like(p[0])
    rows = [torch.stack([p[0], zero, p[2]]), torch.stack([zero, p[1], p[3]]), torch.stack([zero, zero, one])]
    return torch.stack(rows)[None]


def test_gradcheck_depth_from_gamma() -> None:
    s = RandomScene(1, torch.float64, seed=8)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)[:, :, :6, :5].clone().requires_grad_(True)
    kp = torch.tensor([FX, FY, CX, CY], dtype=torch.float64, requires_grad=True)
    normal, height = s.normal.clone().requires_grad_(True), s.height.clone().requires_grad_(True)
    fn = lambda g, k, n, h: G.depth_from_gamma(g, _k_from_params(k), n, h).depth  # noqa: E731
    assert torch.autograd.gradcheck(fn, (gamma, kp, normal, height))


def test_gradcheck_road_homography() -> None:
    s = RandomScene(1, torch.float64, seed=9)
    kp = torch.tensor([FX, FY, CX, CY], dtype=torch.float64, requires_grad=True)
    args = [t.clone().requires_grad_(True) for t in (s.R, s.t, s.normal, s.height)]
    fn = lambda k, R, t, n, h: G.road_homography(_k_from_params(k), _k_from_params(k), R, t, n, h)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (kp, *args))


def test_gradcheck_residual_parallax_flow() -> None:
    s = RandomScene(1, torch.float64, seed=10)
    gamma = G.gamma_from_depth(s.depth, s.K, s.normal, s.height)[:, :, :5, :4].clone().requires_grad_(True)
    args = [t.clone().requires_grad_(True) for t in (s.R, s.t, s.normal, s.height)]
    fn = lambda g, R, t, n, h: G.residual_parallax_flow(g, s.K, R, t, n, h)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (gamma, *args))


# --------------------------------------------------------------------------- bad inputs


def _good() -> dict[str, torch.Tensor]:
    return {
        "gamma": torch.zeros(2, 1, H, W),
        "K": intrinsics(2, torch.float32),
        "normal": level_normal(2, torch.float32),
        "camera_height": torch.tensor([1.5, 1.6]),
    }


@pytest.mark.parametrize(
    ("arg", "value", "message"),
    [
        ("gamma", torch.zeros(2, H, W), "gamma: expected shape (B, 1, H, W), got (2, 24, 40)"),
        ("gamma", torch.zeros(2, 1, H, W, dtype=torch.int64), "gamma: expected a floating-point dtype"),
        ("K", torch.eye(3), "K: expected shape (B, 3, 3), got (3, 3)"),
        ("K", intrinsics(2, torch.float32) * torch.tensor([-1.0, 1.0, 1.0]).view(1, 3, 1), "fx"),
        ("K", intrinsics(2, torch.float32) * torch.tensor([1.0, 0.0, 1.0]).view(1, 3, 1), "fy"),
        ("K", intrinsics(2, torch.float32) * 2, "bottom row"),
        ("K", intrinsics(2, torch.float32).long(), "K: expected a floating-point dtype"),
        ("normal", torch.tensor([[0.0, -2.0, 0.0], [0.0, -1.0, 0.0]]), "normal: must be unit length"),
        ("normal", torch.zeros(2, 4), "normal: expected shape (B, 3)"),
        ("normal", torch.tensor([[0.0, float("nan"), 0.0], [0.0, -1.0, 0.0]]), "normal: contains inf or NaN"),
        ("camera_height", torch.tensor([1.5, 0.0]), "camera_height: must be > 0"),
        ("camera_height", torch.tensor([1.5, -1.0]), "camera_height: must be > 0"),
        ("camera_height", torch.tensor([1.5]), "batch sizes differ"),
        ("camera_height", torch.tensor([[1.5, 1.5]]), "camera_height: expected shape (B)"),
    ],
)
def test_bad_inputs_raise_named_errors(arg: str, value: torch.Tensor, message: str) -> None:
    kwargs = _good()
    kwargs[arg] = value
    with pytest.raises(GeometryInputError) as info:
        G.depth_from_gamma(**kwargs)
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_bad_pose_and_homography_inputs() -> None:
    K, n, h = intrinsics(1, torch.float32), level_normal(1, torch.float32), torch.tensor([1.5])
    with pytest.raises(GeometryInputError, match="R: expected shape"):
        G.road_homography(K, K, torch.eye(3), torch.zeros(1, 3), n, h)
    with pytest.raises(GeometryInputError, match="t: expected a floating-point"):
        G.road_homography(K, K, torch.eye(3)[None], torch.zeros(1, 3, dtype=torch.int32), n, h)
    with pytest.raises(GeometryInputError, match="K_s: focal length fx"):
        G.road_homography(K, K * torch.tensor([0.0, 1.0, 1.0]).view(1, 3, 1), torch.eye(3)[None], torch.zeros(1, 3), n, h)
    with pytest.raises(GeometryInputError, match="T_w_src: expected shape"):
        G.relative_pose(torch.eye(4)[None], torch.eye(4))
    with pytest.raises(GeometryInputError, match="spacing"):
        G.local_normals(torch.ones(1, 1, 4, 4), K, spacing=4)
    with pytest.raises(GeometryInputError, match="depth: must be > 0"):
        G.gamma_from_depth(torch.zeros(1, 1, 4, 4), K, n, h)


def test_mixed_float_dtypes_name_the_arguments() -> None:
    K32, n32, h = intrinsics(1, torch.float32), level_normal(1, torch.float32), torch.tensor([1.5])
    K64, R32, t32 = K32.double(), torch.eye(3)[None], torch.zeros(1, 3)
    with pytest.raises(GeometryInputError, match="dtypes differ: gamma=torch.float32, K=torch.float64"):
        G.depth_from_gamma(torch.zeros(1, 1, 4, 4), K64, n32, h)
    with pytest.raises(GeometryInputError, match="normal=torch.float64"):
        G.gamma_from_depth(torch.ones(1, 1, 4, 4), K32, n32.double(), h)
    with pytest.raises(GeometryInputError, match="dtypes differ"):
        G.road_homography(K32, K64, R32, t32, n32, h)
    with pytest.raises(GeometryInputError, match="dtypes differ"):
        G.residual_parallax_flow(torch.zeros(1, 1, 4, 4), K32, R32.double(), t32, n32, h)
    with pytest.raises(GeometryInputError, match="dtypes differ"):
        G.relative_pose(torch.eye(4)[None], torch.eye(4, dtype=torch.float64)[None])
    G.depth_from_gamma(torch.zeros(1, 1, 4, 4), K32, n32, h.double())  # camera_height is cast: allowed


def test_sizes_and_angles_are_checked() -> None:
    with pytest.raises(GeometryInputError, match="positive integers"):
        G.pixel_rays(intrinsics(1), 3.5, 4)
    with pytest.raises(GeometryInputError, match="must be finite"):
        G.normal_from_pitch_roll(float("nan"))


