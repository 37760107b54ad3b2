"""Procedural road world: a height-field road with relief, markings, curbs and boxes.

Convention:
    World frame: X right, Y down, Z forward along the road (the OpenCV camera axes of a
    level camera looking down the road). The surface is a height field: elevation
    ``e(X, Z)`` (metres, positive UP, i.e. the surface point is ``(X, -e, Z)``).
    ``e = nominal + relief``: the nominal road is the smooth, near-planar surface (grade
    changes along Z and a crowned cross-section); relief is everything a road plane does
    not explain (speed bumps, potholes, curbs and sidewalks, roughness).
    Vertical structures (buildings, walls, poles, vehicles) are world-axis-aligned boxes.
    Vehicles of :class:`TrafficConfig` stand on wheels with their body above the road
    (ground clearance) and shade the road beneath them.

The world is a pure function of (WorldConfig, seed): same inputs, same world.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from adaptation.synthetic.textures import Fbm


@dataclass(frozen=True)
class RoadLayout:
    """Cross-section of the road (metres). The camera's lane is centred on X = 0.

    Attributes:
        lane_width: lane width.
        lanes_left: lanes left of the camera lane (the first one is the opposite direction).
        lanes_right: lanes right of the camera lane.
        camber: cross slope of the crown (fraction, 0.02 = 2 %), apex at the centre line.
        sidewalk_width: sidewalk width on each side (0 = grass verge, no curb).
        curb_height: curb step at the road edges where there is a sidewalk.
        parking_lane: width of a parking strip along the right edge (part of the road).
    """

    lane_width: float = 3.5
    lanes_left: int = 1
    lanes_right: int = 0
    camber: float = 0.015
    sidewalk_width: float = 0.0
    curb_height: float = 0.15
    parking_lane: float = 0.0

    @property
    def x_left(self) -> float:
        return -(self.lanes_left + 0.5) * self.lane_width

    @property
    def x_right(self) -> float:
        return (self.lanes_right + 0.5) * self.lane_width + self.parking_lane

    @property
    def x_centre(self) -> float:
        return -0.5 * self.lane_width if self.lanes_left > 0 else self.x_left


@dataclass(frozen=True)
class ReliefConfig:
    """Road relief (metres; ranges are (min, max) drawn uniformly).

    Attributes:
        bump_spacing: distance between speed bumps along the road; None = no bumps.
        bump_height: speed-bump height (positive).
        bump_length: speed-bump extent along the road.
        pothole_prob: probability that a (pothole_cell) cell holds a pothole.
        pothole_cell: (along Z, across X) cell size of the pothole lattice.
        pothole_depth: pothole depth (positive number, the surface goes down).
        pothole_radius: pothole radius.
        roughness: amplitude of the fine surface roughness.
        grade: initial longitudinal grade (fraction, positive = uphill).
        grade_change_spacing: distance between grade changes; None = constant grade.
        grade_change: max |change| of grade at each change.
        grade_transition: length of each vertical curve.
    """

    bump_spacing: tuple[float, float] | None = None
    bump_height: tuple[float, float] = (0.05, 0.15)
    bump_length: tuple[float, float] = (0.4, 1.0)
    pothole_prob: float = 0.0
    pothole_cell: tuple[float, float] = (7.0, 2.5)
    pothole_depth: tuple[float, float] = (0.03, 0.10)
    pothole_radius: tuple[float, float] = (0.25, 0.7)
    roughness: float = 0.003
    grade: float = 0.0
    grade_change_spacing: tuple[float, float] | None = None
    grade_change: float = 0.03
    grade_transition: tuple[float, float] = (30.0, 80.0)


@dataclass(frozen=True)
class StructureConfig:
    """Vertical structures (metres; ranges are (min, max)).

    Attributes:
        building_prob: chance that a facade segment is a building (else a gap or a wall).
        wall_prob: chance that a non-building segment is a low wall.
        building_height: facade heights.
        setback: distance from the outer sidewalk/verge edge to the facades.
        pole_spacing: distance between poles (both sides); None = none.
        parked_car_prob: chance per 7 m slot of a parked car along the right edge.
        traffic_spacing: distance between stopped vehicles in the left lanes; None = none.
    """

    building_prob: float = 0.5
    wall_prob: float = 0.3
    building_height: tuple[float, float] = (4.0, 14.0)
    setback: float = 1.0
    pole_spacing: tuple[float, float] | None = (25.0, 45.0)
    parked_car_prob: float = 0.0
    traffic_spacing: tuple[float, float] | None = None


@dataclass(frozen=True)
class VehicleType:
    """Proportions of one class of vehicle (metres; ranges are (min, max)).

    Attributes:
        kind: box kind of the body (CAR, VAN, TRUCK, BUS), for its texture.
        length, height: body length and overall height (roof above the road).
        width: body width.
        clearance: height of the body's underside above the road.
        wheel_diameter: wheel diameter (the wheels fill the gap under the body).
    """

    kind: int
    length: tuple[float, float]
    height: tuple[float, float]
    width: float
    clearance: float
    wheel_diameter: float


@dataclass(frozen=True)
class TrafficConfig:
    """Vehicles of real proportions: queued ahead in the camera's lane, in the other lanes
    and parked. Drawn from a random stream of their own, so a world without traffic is
    exactly the world it was before traffic existed.

    Attributes:
        mix: probabilities of car, van, truck and bus (:data:`VEHICLE_TYPES` order).
        ego_queue_gap: gap between queued vehicles in the camera's lane (bumper to
            bumper); None = the camera's lane is free.
        ego_queue_start: distance from the camera's last position in the drive to the
            first queued vehicle's rear at frame 0. A standing queue is that far ahead at the
            drive's end; a moving one (``queue_speed``) is ``(n - 1) * queue_speed`` farther
            by then, so its gaps depend on the clip's length.
        lane_gap: gap between vehicles in the left lanes; None = none.
        parked_prob: chance per slot of a parked vehicle along the right edge.
        queue_speed: metres a frame the camera's-lane queue moves forward (0: it stands; a
            moving queue breaks the static-world assumption of self-supervision, as real
            traffic does). ``ego_queue_start`` places it at frame 0.
    """

    mix: tuple[float, float, float, float] = (0.55, 0.2, 0.15, 0.1)
    ego_queue_gap: tuple[float, float] | None = None
    ego_queue_start: tuple[float, float] = (5.0, 25.0)
    lane_gap: tuple[float, float] | None = (3.0, 25.0)
    parked_prob: float = 0.0
    queue_speed: float = 0.0


@dataclass(frozen=True)
class Appearance:
    """Colours (linear RGB in [0, 1]) and lighting.

    Attributes:
        asphalt: base asphalt albedo.
        asphalt_contrast: amplitude of the asphalt noise texture.
        marking: lane-marking albedo.
        sun: direction towards the sun, world frame (normalised on use).
        ambient: ambient light fraction.
        sky_top, sky_horizon: sky gradient.
        haze_distance: e-folding distance of the haze, metres.
        exposure: global gain.
    """

    asphalt: tuple[float, float, float] = (0.33, 0.33, 0.34)
    asphalt_contrast: float = 0.35
    marking: tuple[float, float, float] = (0.85, 0.85, 0.8)
    sun: tuple[float, float, float] = (0.45, -0.8, -0.4)
    ambient: float = 0.35
    sky_top: tuple[float, float, float] = (0.45, 0.62, 0.9)
    sky_horizon: tuple[float, float, float] = (0.82, 0.87, 0.93)
    haze_distance: float = 400.0
    exposure: float = 1.0


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines a road world except the seed."""

    layout: RoadLayout = field(default_factory=RoadLayout)
    relief: ReliefConfig = field(default_factory=ReliefConfig)
    structures: StructureConfig = field(default_factory=StructureConfig)
    appearance: Appearance = field(default_factory=Appearance)
    traffic: TrafficConfig | None = None

    def __post_init__(self) -> None:
        if self.traffic is not None and self.traffic.parked_prob > 0 and self.structures.parked_car_prob > 0:
            raise ValueError("parked vehicles twice: StructureConfig.parked_car_prob and TrafficConfig.parked_prob "
                             "share the parking strip and would overlap; set one of them")


_TAB_STEP = 0.1  # metres, sampling of the grade-profile table

# Box kinds (index into the per-kind texture logic).
BUILDING, WALL, POLE, CAR, VAN, TRUCK, BUS, WHEEL = range(8)
VEHICLE_KINDS = (CAR, VAN, TRUCK, BUS, WHEEL)
_BODY_KINDS = (CAR, VAN, TRUCK, BUS)

VEHICLE_TYPES = (
    VehicleType(CAR, length=(3.9, 4.9), height=(1.40, 1.65), width=1.8, clearance=0.16, wheel_diameter=0.64),
    VehicleType(VAN, length=(4.8, 6.0), height=(1.9, 2.6), width=2.0, clearance=0.20, wheel_diameter=0.70),
    VehicleType(TRUCK, length=(7.0, 12.0), height=(3.2, 4.0), width=2.5, clearance=0.55, wheel_diameter=1.0),
    VehicleType(BUS, length=(10.5, 12.5), height=(2.9, 3.3), width=2.55, clearance=0.30, wheel_diameter=0.95),
)
"""Car, van, truck and bus, in :attr:`TrafficConfig.mix` order (typical EU dimensions)."""


_CAR_PALETTE = np.array([[0.8, 0.8, 0.8], [0.1, 0.1, 0.11], [0.45, 0.46, 0.48], [0.6, 0.1, 0.08],
                         [0.12, 0.2, 0.45], [0.7, 0.7, 0.72], [0.25, 0.3, 0.25], [0.75, 0.6, 0.2]])
_WHEEL_COLOUR = np.array([0.05, 0.05, 0.055])


def _car_colour(rng: np.random.Generator) -> np.ndarray:
    return _CAR_PALETTE[rng.integers(len(_CAR_PALETTE))] * rng.uniform(0.85, 1.1)


def _fleet_colour(rng: np.random.Generator, kind: int) -> np.ndarray:
    """Vans, trucks and buses are mostly white or grey (road-like: the hard case)."""
    if kind != CAR and rng.uniform() < 0.6:
        return np.full(3, rng.uniform(0.55, 0.9)) * (1.0 + rng.uniform(-0.03, 0.03, size=3))
    return _car_colour(rng)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Boxes:
    """World-axis-aligned boxes: lo, hi (M, 3) corners, colour (M, 3), kind (M,) int."""

    lo: np.ndarray
    hi: np.ndarray
    colour: np.ndarray
    kind: np.ndarray


def _no_boxes() -> Boxes:
    return Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0,), int))


def _concat(a: Boxes, b: Boxes) -> Boxes:
    return Boxes(np.concatenate([a.lo, b.lo]), np.concatenate([a.hi, b.hi]), np.concatenate([a.colour, b.colour]),
                 np.concatenate([a.kind, b.kind]))


class RoadWorld:
    """A deterministic road world along Z in [z_min, z_max] (metres).

    Args:
        config: the world description.
        seed: random seed.
        z_min, z_max: extent along the road that must be populated.
        drive_end: the camera's farthest Z in the drive; a queue in the camera's lane
            starts beyond it (default: ``z_max - 50``).
    """

    def __init__(self, config: WorldConfig, seed: int, z_min: float = -50.0, z_max: float = 400.0,
                 drive_end: float | None = None) -> None:
        self.config = config
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        rel = config.relief
        self._grade_z, self._grade_dg, self._grade_len = self._draw_grades(rng, rel, z_min, z_max)
        self._profile_tables(z_min, z_max)
        self._bump_z, self._bump_h, self._bump_len = self._draw_bumps(rng, rel, z_min, z_max)
        self.boxes = self._draw_boxes(rng, z_min, z_max)
        # Boxes from here on are TrafficConfig's vehicles; only they have shadows and lights
        # (the older parked and passing cars keep their look, so older worlds render as before).
        self._first_traffic = self.boxes.kind.size
        self._queue = np.zeros(self._first_traffic, bool)  # boxes of the camera's-lane queue
        if config.traffic is not None:
            end = z_max - 50.0 if drive_end is None else drive_end
            traffic, queue = self._draw_traffic(np.random.default_rng([self.seed, 7]), z_min, z_max, end)
            self.boxes = _concat(self.boxes, traffic)
            self._queue = np.concatenate([self._queue, queue])
        self._set_shadows()
        self._pot = self._draw_potholes(rng, z_min, z_max)
        s = self.seed * 31
        self._rough = Fbm((0.07, 0.22, 0.7), (0.25, 0.35, 0.4), seed=s + 1)
        self._asphalt = Fbm((0.012, 0.03, 0.08, 0.25, 0.8, 3.0), (0.35, 0.3, 0.25, 0.2, 0.2, 0.25), seed=s + 2)
        self._speckle = Fbm((0.02, 0.05), (1.0, 0.6), seed=s + 3)
        self._grass = Fbm((0.03, 0.1, 0.4, 1.5), (0.3, 0.3, 0.25, 0.25), seed=s + 4)
        self._concrete = Fbm((0.02, 0.08, 0.3, 1.2), (0.2, 0.2, 0.2, 0.3), seed=s + 5)
        self._facade = Fbm((0.05, 0.2, 0.8, 3.0), (0.2, 0.25, 0.25, 0.3), seed=s + 6)
        self.relief_bounds = self._relief_bounds()

    # ------------------------------------------------------------------ drawing
    @staticmethod
    def _draw_grades(rng, rel: ReliefConfig, z_min: float, z_max: float):
        zs, dgs, lens = [], [], []
        if rel.grade_change_spacing is not None:
            z = z_min + rng.uniform(*rel.grade_change_spacing) * 0.5
            while z < z_max + 200.0:
                zs.append(z)
                dgs.append(rng.uniform(-rel.grade_change, rel.grade_change))
                lens.append(rng.uniform(*rel.grade_transition))
                z += rng.uniform(*rel.grade_change_spacing)
        return np.array(zs), np.array(dgs), np.array(lens)

    @staticmethod
    def _draw_bumps(rng, rel: ReliefConfig, z_min: float, z_max: float):
        zs, hs, ls = [], [], []
        if rel.bump_spacing is not None:
            z = z_min + rng.uniform(*rel.bump_spacing) * 0.3
            while z < z_max + 200.0:
                zs.append(z)
                hs.append(rng.uniform(*rel.bump_height))
                ls.append(rng.uniform(*rel.bump_length))
                z += rng.uniform(*rel.bump_spacing)
        # Sentinels far away keep the neighbour lookup branch-free.
        zs = [-1e9] + zs + [1e9]
        hs = [0.0] + hs + [0.0]
        ls = [1.0] + ls + [1.0]
        return np.array(zs), np.array(hs), np.array(ls)

    def _draw_boxes(self, rng, z_min: float, z_max: float) -> Boxes:
        cfg = self.config
        lay, st = cfg.layout, cfg.structures
        lo, hi, col, kind = [], [], [], []

        def add(x0, x1, y_top, z0, z1, colour, k):
            # Boxes sit on the nominal surface; their bottoms go a little below it.
            e = self.nominal(np.array([(x0 + x1) / 2]), np.array([(z0 + z1) / 2]))[0]
            lo.append((x0, -(e + y_top), z0))
            hi.append((x1, -(e - 0.5), z1))
            col.append(colour)
            kind.append(k)

        outer_r = lay.x_right + lay.sidewalk_width + (0.3 if lay.sidewalk_width == 0 else 0.0)
        outer_l = lay.x_left - lay.sidewalk_width - (0.3 if lay.sidewalk_width == 0 else 0.0)
        for side in (1, -1):
            z = z_min
            front = (outer_r if side > 0 else outer_l) + side * st.setback
            while z < z_max + 150.0:
                seg = rng.uniform(8.0, 30.0)
                u = rng.uniform()
                if u < st.building_prob:
                    h = rng.uniform(*st.building_height)
                    base = rng.uniform(0.35, 0.75) * (1.0 + rng.uniform(-0.15, 0.15, size=3))
                    x0, x1 = (front, front + 12.0) if side > 0 else (front - 12.0, front)
                    add(x0, x1, h, z, z + seg - rng.uniform(0.0, 3.0), base, BUILDING)
                elif u < st.building_prob + (1 - st.building_prob) * st.wall_prob:
                    h = rng.uniform(0.6, 2.2)
                    x0, x1 = (front, front + 0.3) if side > 0 else (front - 0.3, front)
                    add(x0, x1, h, z, z + seg, rng.uniform(0.4, 0.65) * (1.0 + rng.uniform(-0.1, 0.1, size=3)), WALL)
                z += seg
            if st.pole_spacing is not None:
                z = z_min + rng.uniform(*st.pole_spacing) * 0.5
                xp = (outer_r - 0.5) if side > 0 else (outer_l + 0.5)
                if lay.sidewalk_width == 0:
                    xp = (lay.x_right + 1.0) if side > 0 else (lay.x_left - 1.0)
                while z < z_max + 150.0:
                    add(xp - 0.09, xp + 0.09, rng.uniform(4.0, 7.0), z, z + 0.18, np.array([0.45, 0.45, 0.47]), POLE)
                    z += rng.uniform(*st.pole_spacing)
        if st.parked_car_prob > 0:
            z = z_min
            # In the parking strip if there is one, else half up on the verge/sidewalk.
            xc = lay.x_right - 0.5 * lay.parking_lane if lay.parking_lane > 0 else lay.x_right + 0.7
            while z < z_max + 150.0:
                if rng.uniform() < st.parked_car_prob:
                    clen = rng.uniform(3.8, 4.8)
                    add(xc - 0.9, xc + 0.9, rng.uniform(1.4, 1.7), z, z + clen, _car_colour(rng), CAR)
                z += 7.0
        if st.traffic_spacing is not None and lay.lanes_left > 0:
            z = z_min + 20.0
            while z < z_max + 150.0:
                lane = rng.integers(1, lay.lanes_left + 1)
                xc = -lane * lay.lane_width + rng.uniform(-0.3, 0.3)
                clen = rng.uniform(3.8, 5.0)
                add(xc - 0.9, xc + 0.9, rng.uniform(1.4, 2.2), z, z + clen, _car_colour(rng), CAR)
                z += rng.uniform(*st.traffic_spacing)
        if not lo:
            return Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0,), int))
        return Boxes(np.array(lo, float), np.array(hi, float), np.array(col, float), np.array(kind, int))

    def _set_shadows(self) -> None:
        body = np.isin(self.boxes.kind, _BODY_KINDS) & (np.arange(self.boxes.kind.size) >= self._first_traffic)
        self._shadow_lo, self._shadow_hi = self.boxes.lo[body], self.boxes.hi[body]

    def at_frame(self, frame: int) -> RoadWorld:
        """The world at frame ``frame`` of a drive: the camera's-lane queue moved forward by
        ``frame * queue_speed`` along the road, everything else as it is; ``self`` when nothing
        moves. Call it on the world as built (the shifts do not compose). Each box follows the
        road's elevation at its own centre, exact on a constant grade; on a vertical curve a
        wheel and its body shift by slightly different heights."""
        speed = self.config.traffic.queue_speed if self.config.traffic is not None else 0.0
        if speed == 0.0 or not self._queue.any():
            return self
        moved = copy.copy(self)
        lo, hi = self.boxes.lo.copy(), self.boxes.hi.copy()
        q = self._queue
        x = 0.5 * (lo[q, 0] + hi[q, 0])
        z = 0.5 * (lo[q, 2] + hi[q, 2])
        dz = frame * speed
        de = self.nominal(x, z + dz) - self.nominal(x, z)  # up; Y is down
        for corner in (lo, hi):
            corner[q, 2] += dz
            corner[q, 1] -= de
        moved.boxes = replace(self.boxes, lo=lo, hi=hi)
        moved._set_shadows()
        return moved

    def _draw_traffic(self, rng: np.random.Generator, z_min: float, z_max: float,
                      drive_end: float) -> tuple[Boxes, np.ndarray]:
        """Vehicles of :class:`TrafficConfig`: body boxes on four wheel boxes each; and which
        boxes are the camera's-lane queue."""
        tr, lay = self.config.traffic, self.config.layout
        lo, hi, col, kind = [], [], [], []

        def vehicle(xc: float, z0: float) -> float:
            """Add a vehicle of a random type whose rear is at ``z0``; returns its length."""
            vt = VEHICLE_TYPES[rng.choice(len(VEHICLE_TYPES), p=np.asarray(tr.mix) / np.sum(tr.mix))]
            length, height = rng.uniform(*vt.length), rng.uniform(*vt.height)
            e = self.nominal(np.array([xc]), np.array([z0 + length / 2]))[0]
            x0, x1 = xc - vt.width / 2, xc + vt.width / 2
            lo.append((x0, -(e + height), z0))
            hi.append((x1, -(e + vt.clearance), z0 + length))
            col.append(_fleet_colour(rng, vt.kind))
            kind.append(vt.kind)
            r = vt.wheel_diameter / 2
            overhang = min(0.9, 0.2 * length)
            for za in (z0 + overhang + r, z0 + length - overhang - r):
                for wx0 in (x0 + 0.05, x1 - 0.35):
                    lo.append((wx0, -(e + vt.clearance + 0.1), za - r))
                    hi.append((wx0 + 0.3, -(e - 0.5), za + r))
                    col.append(_WHEEL_COLOUR)
                    kind.append(WHEEL)
            return length

        if tr.ego_queue_gap is not None:
            z = drive_end + rng.uniform(*tr.ego_queue_start)
            while z < z_max + 150.0:
                z += vehicle(rng.uniform(-0.3, 0.3), z) + rng.uniform(*tr.ego_queue_gap)
        n_queue = len(lo)
        if tr.lane_gap is not None:
            for lane in range(1, lay.lanes_left + 1):
                z = z_min + rng.uniform(0.0, 20.0)
                while z < z_max + 150.0:
                    z += vehicle(-lane * lay.lane_width + rng.uniform(-0.3, 0.3), z) + rng.uniform(*tr.lane_gap)
        if tr.parked_prob > 0:
            xc = lay.x_right - 0.5 * lay.parking_lane if lay.parking_lane > 0 else lay.x_right + 0.8
            z = z_min
            while z < z_max + 150.0:
                z += (vehicle(xc, z) if rng.uniform() < tr.parked_prob else 5.0) + rng.uniform(0.8, 3.0)
        queue = np.arange(len(lo)) < n_queue
        if not lo:
            return _no_boxes(), queue
        return Boxes(np.array(lo, float), np.array(hi, float), np.array(col, float), np.array(kind, int)), queue

    def _relief_bounds(self) -> tuple[float, float]:
        """(min, max) of the relief over the whole world, metres, with a margin."""
        rel, lay = self.config.relief, self.config.layout
        top = max(float(self._bump_h.max()), lay.curb_height if lay.sidewalk_width > 0 else 0.0)
        bottom = rel.pothole_depth[1] if rel.pothole_prob > 0 else 0.0
        margin = 0.01
        return -bottom - margin, top + margin

    # ------------------------------------------------------------------ surface
    def nominal(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Nominal road elevation (grade profile + crown), metres up. Shapes as x."""
        return self._profile(z) + self._crown(x)

    def nominal_gradient(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(de/dX, de/dZ) of the nominal elevation."""
        return self._crown_slope(x), self._grade(z)

    def _profile(self, z: np.ndarray) -> np.ndarray:
        if self._grade_z.size == 0:
            return self.config.relief.grade * z
        return self._lookup(self._profile_tab, z)

    def _grade(self, z: np.ndarray) -> np.ndarray:
        if self._grade_z.size == 0:
            return np.full(np.shape(z), self.config.relief.grade, dtype=np.float64)
        return self._lookup(self._grade_tab, z)

    def _lookup(self, table: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Linear interpolation in a table sampled every _TAB_STEP m from _tab_z0 (clamped at the ends)."""
        q = np.clip((z - self._tab_z0) / _TAB_STEP, 0.0, table.size - 1.000001)
        bad = np.isnan(q)  # rays without a crossing carry NaN through the Newton solve
        q = np.where(bad, 0.0, q)
        i = q.astype(np.int64)
        f = q - i
        return np.where(bad, np.nan, table[i] + f * (table[i + 1] - table[i]))

    def _profile_tables(self, z_min: float, z_max: float) -> None:
        """Tabulate the analytic grade profile (sum of softplus vertical curves) and its slope.

        Interpolation error is below 1e-5 m for the vertical-curve lengths used here.
        """
        self._tab_z0 = z_min - 300.0
        z = np.arange(self._tab_z0, z_max + 600.0, _TAB_STEP)
        p = self.config.relief.grade * z
        g = np.full_like(z, self.config.relief.grade)
        for zk, dg, lk in zip(self._grade_z, self._grade_dg, self._grade_len):
            p = p + dg * lk * (np.logaddexp(0.0, (z - zk) / lk * 4.0) / 4.0)
            g = g + dg / (1.0 + np.exp(-np.clip((z - zk) / lk * 4.0, -60, 60)))
        self._profile_tab, self._grade_tab = p, g

    def _crown(self, x: np.ndarray) -> np.ndarray:
        lay = self.config.layout
        dx = np.clip(x, lay.x_left, lay.x_right) - lay.x_centre
        s = 0.3
        return -lay.camber * (np.sqrt(dx * dx + s * s) - s)

    def _crown_slope(self, x: np.ndarray) -> np.ndarray:
        lay = self.config.layout
        inside = (x > lay.x_left) & (x < lay.x_right)
        dx = np.clip(x, lay.x_left, lay.x_right) - lay.x_centre
        return np.where(inside, -lay.camber * dx / np.sqrt(dx * dx + 0.09), 0.0)

    def relief(self, x: np.ndarray, z: np.ndarray, roughness: bool = False) -> np.ndarray:
        """Relief above the nominal surface, metres (bumps +, potholes -, curbs +).

        The fine roughness (a few mm) is left out of the geometry by default: the renderer
        uses it for shading only (a normal map), the ray-cast hit lies on the smooth relief.
        """
        out = self._bumps(x, z) + self._potholes(x, z) + self._curbs(x)
        if roughness:
            out = out + self.config.relief.roughness * self._rough(x, z)
        return out

    def elevation(self, x: np.ndarray, z: np.ndarray, roughness: bool = False) -> np.ndarray:
        """Surface elevation e(X, Z), metres up (see relief() for the roughness switch)."""
        return self.nominal(x, z) + self.relief(x, z, roughness)

    def _road_fade(self, x: np.ndarray) -> np.ndarray:
        lay = self.config.layout
        return _smoothstep((x - lay.x_left) / 0.3) * _smoothstep((lay.x_right - x) / 0.3)

    def _bump_param(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest bump: (offset along Z from its centre, height, length)."""
        i = np.searchsorted(self._bump_z, z)
        d_hi = self._bump_z[i] - z
        d_lo = z - self._bump_z[i - 1]
        j = np.where(d_lo < d_hi, i - 1, i)
        return z - self._bump_z[j], self._bump_h[j], self._bump_len[j]

    def _bumps(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        if self._bump_z.size <= 2:
            return np.zeros(np.shape(z))
        dz, h, ln = self._bump_param(z)
        q = np.clip(dz / ln, -0.5, 0.5)
        return h * np.cos(np.pi * q) ** 2 * self._road_fade(x)

    def _draw_potholes(self, rng: np.random.Generator, z_min: float, z_max: float) -> np.ndarray | None:
        """Pothole table (nz, nx, 5): centre X, centre Z, radius X, radius Z, depth (0 = none)."""
        rel, lay = self.config.relief, self.config.layout
        if rel.pothole_prob <= 0:
            return None
        cz, cx = rel.pothole_cell
        self._pot_i0 = int(np.floor(z_min / cz)) - 1
        self._pot_j0 = int(np.floor(lay.x_left / cx))
        nz = int(np.ceil((z_max + 260.0) / cz)) - self._pot_i0
        nx = int(np.floor(lay.x_right / cx)) - self._pot_j0 + 1
        iz = (np.arange(nz) + self._pot_i0)[:, None] * np.ones((1, nx))
        ix = (np.arange(nx) + self._pot_j0)[None, :] * np.ones((nz, 1))
        rad = rng.uniform(*rel.pothole_radius, size=(nz, nx))
        rz = rad * rng.uniform(0.8, 1.4, size=(nz, nx))
        depth = rng.uniform(*rel.pothole_depth, size=(nz, nx))
        zc = (iz + 0.5) * cz + rng.uniform(-1, 1, size=(nz, nx)) * np.maximum(cz / 2 - rz, 0.0)
        xc = (ix + 0.5) * cx + rng.uniform(-1, 1, size=(nz, nx)) * np.maximum(cx / 2 - rad, 0.0)
        present = rng.uniform(size=(nz, nx)) < rel.pothole_prob
        on_road = (xc - rad > lay.x_left + 0.2) & (xc + rad < lay.x_right - 0.2)
        return np.stack([xc, zc, rad, rz, np.where(present & on_road, depth, 0.0)], axis=-1)

    def _pothole_param(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(normalised radius rho, depth) of the pothole of the cell holding (x, z)."""
        cz, cx = self.config.relief.pothole_cell
        tab = self._pot
        i = np.clip(np.floor(z / cz).astype(np.int64) - self._pot_i0, 0, tab.shape[0] - 1)
        j = np.clip(np.floor(x / cx).astype(np.int64) - self._pot_j0, 0, tab.shape[1] - 1)
        p = tab[i, j]
        rho = np.sqrt(((x - p[:, 0]) / p[:, 2]) ** 2 + ((z - p[:, 1]) / p[:, 3]) ** 2)
        # Cells off the table hold no pothole (each pothole lies inside its own cell).
        return rho, np.where(rho < 1.0, p[:, 4], 0.0)

    def _potholes(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        if self._pot is None:
            return np.zeros(np.shape(z))
        rho, depth = self._pothole_param(x, z)
        return -depth * (1.0 - _smoothstep((rho - 0.55) / 0.45))

    def _curbs(self, x: np.ndarray) -> np.ndarray:
        lay = self.config.layout
        if lay.sidewalk_width <= 0:
            return np.zeros(np.shape(x))
        w = 0.03
        return lay.curb_height * (_smoothstep((x - lay.x_right) / w) + _smoothstep((lay.x_left - x) / w))

    # ------------------------------------------------------------------ appearance
    def surface_albedo(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Albedo (N, 3) of surface points at (X, Z) with pixel footprint fp (metres)."""
        lay, app = self.config.layout, self.config.appearance
        asph = np.array(app.asphalt)
        t = self._asphalt(x, z, fp) * app.asphalt_contrast
        t = t + 0.25 * app.asphalt_contrast * self._speckle(x, z, fp) ** 3
        col = asph[None, :] * (1.0 + t)[:, None]
        # Lane markings (anti-aliased with the footprint).
        paint = self._markings(x, z, fp)
        if self._bump_z.size > 2:
            dz, h, ln = self._bump_param(z)
            on_bump = (np.abs(dz) < 0.5 * ln) & (h > 0)
            stripes = 0.5 + 0.5 * np.cos(2 * np.pi * (x - z * 0.3) / 1.2)
            soft = np.clip((stripes - 0.5) / np.maximum(fp * 4, 0.05) + 0.5, 0, 1)
            bump_paint = on_bump * soft * self._road_fade(x) * _smoothstep((0.5 * ln - np.abs(dz)) / np.maximum(fp, 0.02))
            col = col * (1 - bump_paint)[:, None] + bump_paint[:, None] * np.array([0.85, 0.72, 0.15])[None, :]
        col = col * (1 - paint)[:, None] + paint[:, None] * np.array(app.marking)[None, :]
        if self._pot is not None:
            rho, depth = self._pothole_param(x, z)
            inside = (depth > 0) * (1.0 - _smoothstep((rho - 0.7) / 0.4))
            col = col * (1.0 - 0.45 * inside)[:, None]
        # Off-road: sidewalk concrete with joints, or grass.
        out_r = x > lay.x_right
        out_l = x < lay.x_left
        outside = out_r | out_l
        if np.any(outside):
            xo, zo, fo = x[outside], z[outside], fp[outside]
            if lay.sidewalk_width > 0:
                dist = np.where(xo > 0, xo - lay.x_right, lay.x_left - xo)
                joint = np.minimum(np.abs(((zo + 0.75) % 1.5) - 0.75), np.abs(((dist + 0.75) % 1.5) - 0.75))
                jmask = 1.0 - _smoothstep((joint - 0.01) / np.maximum(fo, 0.01))
                conc = 0.62 * (1.0 + self._concrete(xo, zo, fo)) * (1.0 - 0.35 * jmask)
                curb = dist < 0.15
                side_col = np.stack([conc, conc * 0.98, conc * 0.95], axis=1)
                side_col[curb] = np.array([0.75, 0.75, 0.73])[None, :] * (1.0 + 0.3 * self._concrete(xo[curb], zo[curb] * 3, fo[curb]))[:, None]
                grass_far = dist > lay.sidewalk_width
            else:
                side_col = np.zeros((xo.size, 3))
                grass_far = np.ones(xo.size, bool)
            if np.any(grass_far):
                g = self._grass(xo[grass_far], zo[grass_far], fo[grass_far])
                side_col[grass_far] = np.array([0.2, 0.33, 0.12])[None, :] * (1.0 + 1.2 * g)[:, None]
            col[outside] = side_col
        # after the verge and sidewalk: a shadow's fringe reaches past the road's edge
        col = col * self._vehicle_shadow(x, z)[:, None]
        return np.clip(col, 0.0, 1.0)

    def _vehicle_shadow(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Light left on the surface at (X, Z) under and around vehicle bodies, in (0, 1]:
        the sky is hidden under a body (ambient occlusion), with a soft 0.3 m fringe."""
        out = np.ones(np.shape(x))
        if self._shadow_lo.shape[0] == 0 or x.size == 0:
            return out
        near = (self._shadow_hi[:, 2] > z.min() - 1.0) & (self._shadow_lo[:, 2] < z.max() + 1.0)
        for lo, hi in zip(self._shadow_lo[near], self._shadow_hi[near]):
            dx = np.maximum(np.maximum(lo[0] - x, x - hi[0]), 0.0)
            dz = np.maximum(np.maximum(lo[2] - z, z - hi[2]), 0.0)
            cover = 1.0 - _smoothstep(np.hypot(dx, dz) / 0.3)
            out = np.minimum(out, 1.0 - 0.7 * cover)
        return out

    def _markings(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Paint coverage in [0, 1]: edge lines (solid), centre and lane lines (dashed)."""
        lay = self.config.layout
        w = 0.12
        soft = np.maximum(fp, 0.01)

        def line(xl: float, dashed: bool) -> np.ndarray:
            m = _smoothstep((0.5 * w - np.abs(x - xl)) / soft + 0.5)
            if dashed:
                ph = (z % 9.0)
                m = m * _smoothstep((3.0 - ph) / soft + 0.5) * _smoothstep(ph / soft + 0.5)
            return m

        paint = line(lay.x_left + 0.25, False) + line(lay.x_right - lay.parking_lane - 0.25, False)
        paint = paint + line(lay.x_centre, lay.lanes_left < 2)
        for k in range(1, lay.lanes_left):
            paint = paint + line(lay.x_centre - k * lay.lane_width, True)
        for k in range(1, lay.lanes_right + 1):
            paint = paint + line(0.5 * lay.lane_width + (k - 1) * lay.lane_width, True)
        return np.clip(paint, 0.0, 1.0)

    def box_albedo(self, idx: np.ndarray, p: np.ndarray, axis: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Albedo (N, 3) of box hits: box index, world point (N, 3), face axis (0, 1, 2)."""
        b = self.boxes
        base = b.colour[idx]
        # Texture coordinates: the two world axes in the face plane.
        u = np.where(axis == 0, p[:, 2], p[:, 0])
        v = np.where(axis == 1, p[:, 2], p[:, 1])
        tex = self._facade(u, v, fp)
        kind = b.kind[idx]
        shade = 1.0 + 0.8 * tex
        # Buildings: window grid on facades.
        win = (kind == BUILDING) & (axis != 1)
        if np.any(win):
            wu = np.abs(((u[win] + 0.9) % 3.0) - 1.5)
            wv = np.abs(((v[win] + 0.6) % 3.2) - 1.6)
            m = _smoothstep((0.6 - wu) / np.maximum(fp[win], 0.02)) * _smoothstep((0.8 - wv) / np.maximum(fp[win], 0.02))
            shade[win] = shade[win] * (1.0 - 0.65 * m)
        # Cars: dark window band in the upper part.
        car = kind == CAR
        if np.any(car):
            top = b.lo[idx[car], 1]
            rel_h = (p[car, 1] - top) / np.maximum(b.hi[idx[car], 1] - top, 1e-6)  # 0 at roof, 1 at bottom
            band = _smoothstep((rel_h - 0.12) / 0.05) * _smoothstep((0.42 - rel_h) / 0.05) * (axis[car] != 1)
            shade[car] = shade[car] * (1.0 - 0.7 * band)
        fleet = np.isin(kind, (VAN, TRUCK, BUS)) & (axis != 1)
        if np.any(fleet):
            shade[fleet] = shade[fleet] * self._fleet_shade(idx[fleet], p[fleet], axis[fleet], fp[fleet])
        lights = np.isin(kind, _BODY_KINDS) & (axis == 2) & (idx >= self._first_traffic)
        if np.any(lights):
            base[lights] = self._rear_lights(idx[lights], p[lights], base[lights], fp[lights])
        return np.clip(base * shade[:, None], 0.0, 1.0)

    def _fleet_shade(self, idx: np.ndarray, p: np.ndarray, axis: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Vans and buses: a window band (a bus's runs along its sides); trucks: the rear
        doors' seam and a dark bumper. Multiplies the shade of vertical faces."""
        b = self.boxes
        top, bottom = b.lo[idx, 1], b.hi[idx, 1]
        rel_h = (p[:, 1] - top) / np.maximum(bottom - top, 1e-6)  # 0 at roof, 1 at the underside
        soft = np.maximum(fp, 0.02) / np.maximum(bottom - top, 1e-6)
        kind = b.kind[idx]
        band_lo = np.where(kind == VAN, 0.08, 0.1)
        band_hi = np.where(kind == VAN, 0.38, 0.45)
        band = _smoothstep((rel_h - band_lo) / soft) * _smoothstep((band_hi - rel_h) / soft)
        band = band * ((kind == BUS) | ((kind == VAN) & (axis == 2)))
        centre = 0.5 * (b.lo[idx, 0] + b.hi[idx, 0])
        seam = (kind == TRUCK) & (axis == 2) & (np.abs(p[:, 0] - centre) < np.maximum(fp, 0.03))
        bumper = (kind == TRUCK) & (rel_h > 0.9)
        return (1.0 - 0.7 * band) * (1.0 - 0.5 * seam) * (1.0 - 0.6 * bumper)

    def _rear_lights(self, idx: np.ndarray, p: np.ndarray, base: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Red lamps in the outer lower corners of the faces across the road (front and rear alike)."""
        b = self.boxes
        above_bottom = b.hi[idx, 1] - p[:, 1]
        edge = np.minimum(p[:, 0] - b.lo[idx, 0], b.hi[idx, 0] - p[:, 0])
        soft = np.maximum(fp, 0.02)
        lamp = (_smoothstep((0.3 - edge) / soft) * _smoothstep((above_bottom - 0.35) / soft)
                * _smoothstep((0.65 - above_bottom) / soft))
        return base * (1.0 - lamp)[:, None] + lamp[:, None] * np.array([0.75, 0.08, 0.05])[None, :]
