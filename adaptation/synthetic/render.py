"""Ray-cast renderer of the synthetic road world with exact per-pixel ground truth.

Convention:
    OpenCV camera frame, pixel centres at integer (u, v), (0, 0) top-left, images channels-
    last (H, W, 3) uint8 RGB. Rays ``r = K^-1 [u, v, 1]`` have ``r_z = 1``, so the ray
    parameter IS the z-depth. Ground truth uses the frame's road plane (see camera.py):
    ``height = n . P + h_c``, ``gamma = height / depth``, hence
    ``depth == h_c / (gamma - n . r)`` on every valid pixel. Invalid pixels (sky, beyond
    max_depth) have depth 0, height 0 and gamma = n . r (the limit of h/d at infinity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adaptation.synthetic.camera import CameraPose
from adaptation.synthetic.world import VEHICLE_KINDS, RoadWorld


@dataclass(frozen=True)
class RenderSettings:
    """Renderer knobs.

    Attributes:
        march_steps: coarse steps through the relief slab per ray.
        bisect_steps: bisection refinements after the first sign change.
        road_far: farthest road distance searched, metres (z-depth).
        max_depth: pixels farther than this are marked invalid (drawn, but no GT).
        noise_sigma: Gaussian sensor noise, 8-bit levels (0 = none).
    """

    march_steps: int = 16
    bisect_steps: int = 10
    road_far: float = 250.0
    max_depth: float = 300.0
    noise_sigma: float = 0.0


@dataclass(frozen=True)
class SyntheticFrame:
    """One rendered frame with exact ground truth.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        depth: (H, W) float32 z-depth, metres; 0 where not valid.
        height: (H, W) float32 height above the frame's road plane, metres (0 where not valid).
        gamma: (H, W) float32 height / depth (n . r where not valid).
        valid: (H, W) bool, finite geometry (no sky, depth <= max_depth).
        road: (H, W) bool, the ray hit the road surface between the road edges.
        vehicle: (H, W) bool, the ray hit a vehicle (body or wheel) within max_depth.
        normal: (3,) float64 unit road-plane normal, camera frame, pointing up.
        camera_height: h_c, metres.
        pose: (4, 4) float64 camera-to-world.
        K: (3, 3) float64 intrinsics of this image.
        index: frame number in its clip.
    """

    image: np.ndarray
    depth: np.ndarray
    height: np.ndarray
    gamma: np.ndarray
    valid: np.ndarray
    road: np.ndarray
    vehicle: np.ndarray
    normal: np.ndarray
    camera_height: float
    pose: np.ndarray
    K: np.ndarray
    index: int


def _box_hits(world: RoadWorld, C: np.ndarray, D: np.ndarray, R: np.ndarray, K: np.ndarray, far: float):
    """Nearest box hit per pixel: (t (H, W) inf = none, box index, face axis)."""
    H, W = D.shape[:2]
    t_best = np.full((H, W), np.inf)
    idx = np.full((H, W), -1, dtype=np.int64)
    axis = np.zeros((H, W), dtype=np.int64)
    b = world.boxes
    if b.lo.shape[0] == 0:
        return t_best, idx, axis
    near = (b.hi[:, 2] > C[2] - 1.0) & (b.lo[:, 2] < C[2] + far)
    corners_sel = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / D
        for m in np.nonzero(near)[0]:
            lo, hi = b.lo[m], b.hi[m]
            corners = np.where(corners_sel == 0, lo, hi)  # 8x3
            pc = (corners - C) @ R  # world -> camera: R^T (P - C), row form
            if np.all(pc[:, 2] > 0.05):
                uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
                u0 = int(max(np.floor(uv[:, 0].min()), 0))
                u1 = int(min(np.ceil(uv[:, 0].max()) + 1, W))
                v0 = int(max(np.floor(uv[:, 1].min()), 0))
                v1 = int(min(np.ceil(uv[:, 1].max()) + 1, H))
                if u0 >= u1 or v0 >= v1:
                    continue
            elif np.all(pc[:, 2] <= 0.05):
                continue
            else:
                u0, u1, v0, v1 = 0, W, 0, H
            iv = inv[v0:v1, u0:u1]
            t1 = (lo - C) * iv
            t2 = (hi - C) * iv
            tmin = np.fmin(t1, t2)
            tmax = np.fmax(t1, t2)
            ax = np.argmax(tmin, axis=-1)
            t_in = np.take_along_axis(tmin, ax[..., None], axis=-1)[..., 0]
            t_out = tmax.min(axis=-1)
            hit = (t_in <= t_out) & (t_in > 0.05)
            sub = t_best[v0:v1, u0:u1]
            better = hit & (t_in < sub)
            sub[better] = t_in[better]
            idx[v0:v1, u0:u1][better] = m
            axis[v0:v1, u0:u1][better] = ax[better]
    return t_best, idx, axis


def _nominal_crossing(world: RoadWorld, C, D, off: float, t0: np.ndarray) -> np.ndarray:
    """Newton solve of t where the ray is ``off`` metres above the nominal surface (nan = none)."""
    t = t0.copy()
    with np.errstate(invalid="ignore", over="ignore"):
        return _newton(world, C, D, off, t)


def _newton(world: RoadWorld, C, D, off: float, t: np.ndarray) -> np.ndarray:
    for _ in range(6):
        x = C[0] + t * D[:, 0]
        z = C[2] + t * D[:, 2]
        g = -(C[1] + t * D[:, 1]) - world.nominal(x, z) - off
        ex, ez = world.nominal_gradient(x, z)
        dg = -D[:, 1] - ex * D[:, 0] - ez * D[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dg < -1e-9, t - g / dg, np.nan)
    x = C[0] + t * D[:, 0]
    z = C[2] + t * D[:, 2]
    g = -(C[1] + t * D[:, 1]) - world.nominal(x, z) - off
    return np.where((np.abs(g) < 1e-3) & (t > 0), t, np.nan)


def _road_hits(world: RoadWorld, pose: CameraPose, D: np.ndarray, t_limit: np.ndarray, s: RenderSettings) -> np.ndarray:
    """First intersection of rays (N, 3) with the height field before t_limit (inf = none)."""
    C = pose.T_world_cam[:3, 3]
    n = D.shape[0]
    t_hit = np.full(n, np.inf)
    rmin, rmax = world.relief_bounds
    ndot = D @ pose.normal_world
    with np.errstate(divide="ignore", invalid="ignore"):
        t0_top = np.where(ndot < 0, (rmax - pose.camera_height) / ndot, np.nan)
        t0_bot = np.where(ndot < 0, (rmin - pose.camera_height) / ndot, np.nan)
    cand = np.nonzero(np.isfinite(t0_top) & (t0_top < np.minimum(t_limit, s.road_far) * 1.5))[0]
    if cand.size == 0:
        return t_hit
    Dc = D[cand]
    t_top = _nominal_crossing(world, C, Dc, rmax, t0_top[cand])
    t_bot = _nominal_crossing(world, C, Dc, rmin, t0_bot[cand])
    t_top = np.maximum(t_top, 0.05)
    lim = np.minimum(t_limit[cand], s.road_far)
    t_bot = np.where(np.isfinite(t_bot), np.minimum(t_bot, lim), lim)
    ok = np.isfinite(t_top) & (t_top < lim)
    cand, Dc, t_top, t_bot = cand[ok], Dc[ok], t_top[ok], t_bot[ok]

    def above(t: np.ndarray, rows: np.ndarray) -> np.ndarray:
        d = Dc[rows]
        x = C[0] + t * d[:, 0]
        z = C[2] + t * d[:, 2]
        return -(C[1] + t * d[:, 1]) - world.elevation(x, z)

    # Coarse march: find the first step where the ray is below the surface.
    lo = t_top.copy()
    hi = np.full_like(t_top, np.nan)
    todo = np.arange(cand.size)
    g0 = above(t_top, todo)
    start_below = g0 <= 0
    hi[start_below] = t_top[start_below]
    todo = todo[~start_below]
    for k in range(1, s.march_steps + 1):
        if todo.size == 0:
            break
        t = t_top[todo] + (t_bot[todo] - t_top[todo]) * (k / s.march_steps)
        below = above(t, todo) <= 0
        hi[todo[below]] = t[below]
        lo[todo[~below]] = t[~below]
        todo = todo[~below]
    found = np.nonzero(np.isfinite(hi))[0]
    a, b = lo[found], hi[found]
    for _ in range(s.bisect_steps):
        mid = 0.5 * (a + b)
        below = above(mid, found) <= 0
        b = np.where(below, mid, b)
        a = np.where(below, a, mid)
    t_hit[cand[found]] = b
    return t_hit


def render_frame(world: RoadWorld, pose: CameraPose, K: np.ndarray, width: int, height: int,
                 settings: RenderSettings = RenderSettings(), index: int = 0,
                 rng: np.random.Generator | None = None) -> SyntheticFrame:
    """Render one frame and its ground truth.

    Args:
        world: the road world.
        pose: camera pose and road plane (camera_pose()).
        K: (3, 3) intrinsics for this image size.
        width, height: image size, pixels.
        settings: renderer knobs.
        index: frame number stored in the result.
        rng: generator for sensor noise (needed when settings.noise_sigma > 0).

    Return:
        SyntheticFrame with (height, width) maps.
    """
    R = pose.T_world_cam[:3, :3]
    C = pose.T_world_cam[:3, 3]
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    r = pix @ np.linalg.inv(K).T  # HxWx3, r_z = 1
    D = r @ R.T  # world direction per unit z-depth
    app = world.config.appearance

    t_box, box_idx, box_axis = _box_hits(world, C, D, R, K, settings.max_depth)
    Df = D.reshape(-1, 3)
    t_road = _road_hits(world, pose, Df, t_box.reshape(-1), settings)
    t_boxf = t_box.reshape(-1)
    is_road = t_road < t_boxf
    t = np.where(is_road, t_road, t_boxf)
    hit = np.isfinite(t)
    is_box = hit & ~is_road

    n_pix = Df.shape[0]
    dnorm = np.linalg.norm(Df, axis=1)
    Dhat = Df / dnorm[:, None]
    rng_dist = np.where(hit, t * dnorm, np.inf)
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    sun = np.array(app.sun) / np.linalg.norm(app.sun)
    col = np.zeros((n_pix, 3))

    # Sky: vertical gradient on the ray's elevation angle.
    up = np.clip(-Dhat[:, 1], 0.0, 1.0) ** 0.6
    sky = (1 - up)[:, None] * np.array(app.sky_horizon) + up[:, None] * np.array(app.sky_top)
    col[~hit] = sky[~hit]

    P = C[None, :] + np.where(hit, t, 0.0)[:, None] * Df
    if np.any(is_road):
        ir = np.nonzero(is_road)[0]
        x, z = P[ir, 0], P[ir, 2]
        cos_inc = np.abs(Dhat[ir] @ pose.normal_world)
        fp = rng_dist[ir] / f / np.sqrt(np.maximum(cos_inc, 0.05))
        eps = np.clip(fp, 0.01, 0.3)
        ex = (world.elevation(x + eps, z, True) - world.elevation(x - eps, z, True)) / (2 * eps)
        ez = (world.elevation(x, z + eps, True) - world.elevation(x, z - eps, True)) / (2 * eps)
        nrm = np.stack([-ex, -np.ones_like(ex), -ez], axis=1)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        shade = app.ambient + (1 - app.ambient) * np.clip(nrm @ sun, 0.0, None)
        col[ir] = world.surface_albedo(x, z, fp) * shade[:, None]
    if np.any(is_box):
        ib = np.nonzero(is_box)[0]
        bi = box_idx.reshape(-1)[ib]
        ax = box_axis.reshape(-1)[ib]
        nrm = np.zeros((ib.size, 3))
        nrm[np.arange(ib.size), ax] = -np.sign(Df[ib, ax])
        cos_inc = np.abs(np.sum(nrm * Dhat[ib], axis=1))
        fp = rng_dist[ib] / f / np.sqrt(np.maximum(cos_inc, 0.05))
        shade = app.ambient + (1 - app.ambient) * np.clip(nrm @ sun, 0.0, None)
        col[ib] = world.box_albedo(bi, P[ib], ax, fp) * shade[:, None]
    haze = np.exp(-np.where(hit, rng_dist, 0.0) / app.haze_distance)[:, None]
    col[hit] = col[hit] * haze[hit] + (1 - haze[hit]) * np.array(app.sky_horizon)
    img = col.reshape(height, width, 3) * app.exposure * 255.0
    if settings.noise_sigma > 0:
        gen = rng if rng is not None else np.random.default_rng(index)
        img = img + gen.normal(0.0, settings.noise_sigma, img.shape)
    image = np.clip(np.round(img), 0, 255).astype(np.uint8)

    # Ground truth with the frame's road plane.
    valid = hit & (t <= settings.max_depth)
    h = P @ pose.normal_world + pose.plane_offset
    n_dot_r = r.reshape(-1, 3) @ pose.normal_cam
    with np.errstate(divide="ignore", invalid="ignore"):
        gamma = np.where(valid, h / t, n_dot_r)
    lay = world.config.layout
    road = is_road & valid & (P[:, 0] > lay.x_left) & (P[:, 0] < lay.x_right)
    shape = (height, width)
    vehicle = np.zeros(n_pix, bool)
    vehicle[is_box] = np.isin(world.boxes.kind[box_idx.reshape(-1)[is_box]], VEHICLE_KINDS)
    return SyntheticFrame(
        image=image,
        depth=np.where(valid, t, 0.0).reshape(shape).astype(np.float32),
        height=np.where(valid, h, 0.0).reshape(shape).astype(np.float32),
        gamma=gamma.reshape(shape).astype(np.float32),
        valid=valid.reshape(shape),
        road=road.reshape(shape),
        vehicle=(vehicle & valid).reshape(shape),
        normal=pose.normal_cam.copy(),
        camera_height=pose.camera_height,
        pose=pose.T_world_cam.copy(),
        K=np.asarray(K, dtype=np.float64).copy(),
        index=index,
    )
