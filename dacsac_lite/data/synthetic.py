"""The synthetic driving world (DESIGN §4): a street rendered by exact ray casting, with full ground truth.

The world (metres, OpenCV axes: x right, y down, z forward; world = camera 0 at frame 0):

- the road is the plane `y = camera_height`; sidewalks are boxes raised by a kerb;
- facades are boxes on both sides with a varying setback (gaps show a back wall further out);
- the sky is the plane `z = Z_sky`, a far but static surface, so it warps rigidly like everything else;
- cars stand on the road: parked ones (static, kept clear of the moving cars' paths) and moving ones with
  their own speed and yaw rate: a lead car in the camera's lane, an oncoming car in the other lane, a
  second oncoming car beyond it (which partly hides it) turning off, then repeating. No two cars overlap.

A car is a union of six rigid convex parts in its own frame (origin at the centre of the box of size
`object_sizes` holding them all, the car-to-world pose `object_poses`), all with the car's id and motion:
a body raised above the road (ground clearance: the road shows under it between the wheels), its bonnet
sloping to the nose and its tail chamfered; a cabin on it, narrower than the body with sloped sides, set
back from the front, with sloped windscreen and rear window, up to the roof; four wheels, 12-sided prisms
standing on the road just inside the body's sides. So a car fills its 2D box far less than a box would
(`box_fill` measures it). Each part is an intersection of slabs `lo <= n.x <= hi` (a lone face has
lo = -inf); a static box is the same with the three axis slabs.

Every pixel centre casts a ray `X(t) = o + t d` with `d = R K^-1 [u, v, 1]^T`; it is intersected
analytically with the two planes and, by the slab method generalised to any slab normal, with every
convex piece (static box or car part, in its own frame) whose screen rectangle holds the pixel; the
nearest hit wins. Because the camera-frame direction has z = 1, the ray parameter `t` is the depth.

Colours are functions of surface coordinates (world coordinates on static surfaces, the car's own
coordinates on cars) and of the face hit, so a surface point has the same colour in every frame
(brightness constancy, no lighting). Cars: paint with noise and a stripe on the body and the roof, lamps
on the body's front and back, dark glass on the cabin's other faces, dark tyres. Like a real camera
integrating light over a pixel, textures are box-filtered over the pixel's footprint on the surface (ray
differentials on the plane of the face hit): stripes, windows, glass and lamps use the exact box-filtered
pulse, noise octaves finer than the footprint fade to their mean. This keeps far surfaces free of
aliasing, which would otherwise break photometric matching between frames.

Ground truth per frame: depth (z in camera coordinates), instance ids (car id, 0 = not an object),
2D boxes of the visible cars (tight around their visible pixels), and, from frame t to t+1, optical
flow (valid where the point is still in front of camera t+1) and the residual object motion
`X_{t+1} - T_{t->t+1} X_t` in camera t+1 coordinates (zero on static points).
"""

from __future__ import annotations

import argparse
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from dacsac_lite.cli import positive_int
from dacsac_lite.data import format as fmt
from dacsac_lite.data.boxes import add_random_margin
from dacsac_lite.outputs import staged_folder

# KITTI raw camera 02 (2011_09_26): focal length and principal point at 1242 x 375 pixels.
KITTI_SIZE = (375, 1242)
KITTI_FOCAL = 721.5377
KITTI_CENTRE = (609.5593, 172.854)

# Surface kinds (what a ray hit) and box materials.
ROAD, SKY, BOX = 0, 1, 2
SIDEWALK, FACADE = 0, 1

# For a face whose normal is along axis k, the two in-plane texture axes (s, r).
_TANGENTS = torch.tensor([[2, 1], [0, 2], [0, 1]])
_EPS = 1e-4
_NEAR = 0.05  # points nearer than this to a camera's image plane are not seen / have no flow
_NOISE_SIZE = 1024


@dataclass
class WorldOptions:
    """The knobs of `render_sequence(..., **options)`; lengths in metres, motion per frame."""

    camera_height: float = 1.65  # camera above the road
    speed: float = 1.0  # camera speed along the road (m/frame), jittered by +-10 % per seed
    weave: float = 0.5  # amplitude (m) of the camera's lateral weave, which makes it yaw
    weave_period: float = 32.0  # frames per weave
    lane_width: float = 3.0  # two lanes, the camera drives in the right one
    parked_cars: int = 8  # static cars along both kerbs
    moving_cars: int = 3  # lead car, oncoming car, turning oncoming car beyond it, then repeating
    car_speed: tuple[float, float] = (0.5, 1.4)  # speed range (m/frame) of oncoming / turning cars
    turn_rate: float = 0.02  # largest |yaw rate| (rad/frame) of turning cars (less if they would leave the road)
    sky_distance: float = 85.0  # distance of the sky plane ahead of the middle frame's camera (see `_sky_plane`)
    min_box_pixels: int = 20  # visible cars with fewer pixels get no 2D box,
    min_box_size: int = 4  # nor those whose box is thinner than this (pixels) in either direction

    def __post_init__(self) -> None:
        positive = ("camera_height", "speed", "weave_period", "lane_width", "sky_distance")
        bad = [n for n in positive if not getattr(self, n) > 0]
        non_negative = ("weave", "parked_cars", "moving_cars", "turn_rate", "min_box_pixels", "min_box_size")
        bad += [n for n in non_negative if getattr(self, n) < 0]
        if not 0 < self.car_speed[0] <= self.car_speed[1]:
            bad.append("car_speed (need 0 < low <= high)")
        if bad:
            raise ValueError(f"invalid synthetic-world option(s): {', '.join(bad)} (got {self})")


@dataclass
class SyntheticSequence:
    """One rendered sequence; T frames of H x W, all torch tensors (float32 unless said)."""

    images: torch.Tensor  # [T,3,H,W] in [0,1]
    depth: torch.Tensor  # [T,1,H,W] z in camera coordinates
    K: torch.Tensor  # [3,3]
    cam_to_world: torch.Tensor  # [T,4,4]
    instance_masks: torch.Tensor  # [T,1,H,W] int64, car id, 0 = not an object
    moving_masks: torch.Tensor  # [T,1,H,W] bool, pixels of moving cars
    boxes: list[torch.Tensor]  # T x [N_t,4] (x1, y1, x2, y2), half-open, tight around each mask
    box_ids: list[torch.Tensor]  # T x [N_t] int64, the car id of each box
    moving: dict[int, bool]  # car id -> moves in the world
    object_poses: torch.Tensor  # [T,M,4,4] car-to-world of car id m+1 (box centre, x right, y down, z forward)
    object_sizes: torch.Tensor  # [M,3] (width, height, length) of car id m+1 (the box holding all its parts)
    object_parts: torch.Tensor  # [M,6,K,5] body, cabin, 4 wheels of car id m+1 as slabs lo <= n.x <= hi (n, lo, hi)
    # in the car's frame (lo = -inf for a lone face; rows (0, 0, 0, -inf, inf) pad and constrain nothing)
    flow: torch.Tensor  # [T-1,2,H,W] (du, dv) from frame t to t+1
    flow_valid: torch.Tensor  # [T-1,1,H,W] bool: the point is in front of camera t+1 (else flow = 0)
    residual: torch.Tensor  # [T-1,3,H,W] X_{t+1} - T_{t->t+1} X_t in camera t+1 coordinates


@dataclass
class _World:
    """Scene layout: static boxes, cars (convex parts) with per-frame poses, planes, materials."""

    road_y: float
    sky_z: float
    static_centre: torch.Tensor  # [S,3]
    static_half: torch.Tensor  # [S,3]
    static_slabs: torch.Tensor  # [S,3,5] each box as its axis slabs lo <= n.x <= hi about its centre
    static_material: torch.Tensor  # [S] SIDEWALK or FACADE
    static_colour: torch.Tensor  # [S,3]
    static_offset: torch.Tensor  # [S] window pattern offset along the facade
    car_half: torch.Tensor  # [M,3] half extents (width, height, length) of the box holding all parts
    car_slabs: torch.Tensor  # [M,6,_PART_SLABS,5] body, cabin, 4 wheels as slabs lo <= n.x <= hi (car frame)
    car_part_centre: torch.Tensor  # [M,6,3] centre of each part's bounding box (car frame)
    car_part_half: torch.Tensor  # [M,6,3] half extents of each part's bounding box
    car_trim: torch.Tensor  # [M,4] paint layout (car frame): belt line y, sill y, pillar z, lamps' top y
    car_colour: torch.Tensor  # [M,3]
    car_moving: torch.Tensor  # [M] bool
    car_poses: np.ndarray  # [T,M,4,4] float64 car-to-world
    lane_width: float


# ----------------------------------------------------------------------------------------------
# Camera and motion
# ----------------------------------------------------------------------------------------------


def kitti_intrinsics(height: int, width: int) -> torch.Tensor:
    """KITTI's K scaled from 1242 x 375 to `width` x `height` (rows 0 and 1 scaled, DESIGN §2) -> [3,3]."""
    sy, sx = height / KITTI_SIZE[0], width / KITTI_SIZE[1]
    fx, fy, cx, cy = KITTI_FOCAL * sx, KITTI_FOCAL * sy, KITTI_CENTRE[0] * sx, KITTI_CENTRE[1] * sy
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _yaw_pose(yaw: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Rigid transforms rotating by `yaw` about the y axis then translating: [...], [...,3] -> [...,4,4]."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.zeros(yaw.shape + (4, 4))
    T[..., 0, 0], T[..., 0, 2], T[..., 2, 0], T[..., 2, 2] = c, s, -s, c
    T[..., 1, 1] = T[..., 3, 3] = 1.0
    T[..., :3, 3] = centre
    return T


def _camera_trajectory(num_frames: int, opt: WorldOptions, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world [T,4,4]: right lane, forward along z, weaving sideways, heading along its path."""
    speed = opt.speed * rng.uniform(0.9, 1.1)
    phase = rng.uniform(0, 2 * np.pi)
    omega = 2 * np.pi / opt.weave_period
    t = np.arange(num_frames, dtype=np.float64)
    x = opt.lane_width / 2 + opt.weave * (np.sin(omega * t + phase) - np.sin(phase))
    z = speed * t
    yaw = np.arctan2(opt.weave * omega * np.cos(omega * t + phase), speed)
    return _yaw_pose(yaw, np.stack([x, np.zeros_like(x), z], -1))


def _drive(start: np.ndarray, heading: float, speed: float, yaw_rate: float, num_frames: int) -> np.ndarray:
    """Car-to-world [T,4,4] of a car driving at constant speed and yaw rate (midpoint heading per step)."""
    yaw = heading + yaw_rate * np.arange(num_frames)
    step_yaw = yaw[:-1] + 0.5 * yaw_rate
    steps = speed * np.stack([np.sin(step_yaw), np.zeros_like(step_yaw), np.cos(step_yaw)], -1)
    centre = start + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, 0)], 0)
    return _yaw_pose(yaw, centre)


# ----------------------------------------------------------------------------------------------
# Scene layout
# ----------------------------------------------------------------------------------------------


_FACADE_COLOURS = np.array(
    [[0.72, 0.62, 0.50], [0.60, 0.38, 0.30], [0.80, 0.78, 0.70], [0.55, 0.60, 0.62], [0.75, 0.66, 0.45]]
)
_CAR_COLOURS = np.array(
    [[0.75, 0.08, 0.06], [0.10, 0.22, 0.60], [0.85, 0.85, 0.82], [0.12, 0.12, 0.13], [0.55, 0.57, 0.60]]
    + [[0.15, 0.45, 0.20], [0.90, 0.65, 0.10]]
)


def _muted_colour(rng: np.random.Generator) -> np.ndarray:
    """A plaster / brick facade colour."""
    return np.clip(rng.choice(_FACADE_COLOURS) * rng.uniform(0.8, 1.1) + rng.normal(0, 0.03, 3), 0.05, 0.95)


def _car_colour(rng: np.random.Generator) -> np.ndarray:
    """A car paint colour."""
    return np.clip(rng.choice(_CAR_COLOURS) * rng.uniform(0.85, 1.1) + rng.normal(0, 0.02, 3), 0.03, 0.97)


def _static_boxes(z_range: tuple[float, float], opt: WorldOptions, rng: np.random.Generator) -> list[tuple]:
    """Sidewalks, buildings with varying setback and gaps, back walls, on both sides of the road.

    Each box is (lo[3], hi[3], material, colour[3], window offset); |x| runs from `near` to `far`.
    """
    h, kerb = opt.camera_height, opt.lane_width + 2.0
    back = kerb + 11.0
    z0, z1 = z_range
    boxes = []

    def add(side: float, near: float, far: float, top: float, z: tuple, material: int, colour: np.ndarray) -> None:
        xa, xb = sorted((side * near, side * far))
        boxes.append(((xa, top, z[0]), (xb, h + 0.5, z[1]), material, colour, rng.uniform(0, 3)))

    for side in (-1.0, 1.0):
        add(side, kerb, back, h - 0.15, (z0, z1), SIDEWALK, np.array([0.58, 0.56, 0.53]))
        add(side, back, back + 2.0, h - 25.0, (z0, z1), FACADE, _muted_colour(rng) * 0.8)
        z = z0
        while z < z1:
            length = rng.uniform(8.0, 20.0)
            if rng.uniform() < 0.2:  # a gap: the back wall shows
                z += rng.uniform(3.0, 8.0)
                continue
            setback, top = rng.uniform(kerb + 1.5, kerb + 4.0), h - rng.uniform(6.0, 20.0)
            add(side, setback, back, top, (z, min(z + length, z1)), FACADE, _muted_colour(rng))
            z += length
    return boxes


# ----------------------------------------------------------------------------------------------
# Car model: a union of convex parts in the car's frame
# ----------------------------------------------------------------------------------------------

_BODY, _CABIN = 0, 1  # part indices of a car; parts 2-5 are its wheels
_WHEEL_SIDES = 12  # a wheel is a regular prism with this many sides around its axle
_PART_SLABS = _WHEEL_SIDES // 2 + 1  # slabs per car part (a wheel's count; the others are padded)
_NO_SLAB = np.array([0.0, 0.0, 0.0, -np.inf, np.inf])  # pads a part's slab list, constrains nothing


def _range(axis: int, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`lo <= x_axis <= hi` as half-spaces [2,4] (n.x <= d) and its bounds lo [3], hi [3]."""
    planes = np.zeros((2, 4))
    planes[0, axis], planes[0, 3] = 1.0, hi
    planes[1, axis], planes[1, 3] = -1.0, -lo
    box_lo, box_hi = np.full(3, -np.inf), np.full(3, np.inf)
    box_lo[axis], box_hi[axis] = lo, hi
    return planes, box_lo, box_hi


def _prism(points: np.ndarray, axes: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prism over the convex polygon `points` [K,2] (in order) of the plane `axes`: half-spaces [K,4]
    and its bounds lo [3], hi [3] (infinite along the third axis)."""
    edge = np.roll(points, -1, 0) - points
    n2 = np.stack([edge[:, 1], -edge[:, 0]], -1) / np.linalg.norm(edge, axis=1, keepdims=True)
    d = (n2 * points).sum(1)
    outward = np.where((n2 @ points.mean(0)) < d, 1.0, -1.0)  # the centroid is inside
    planes = np.zeros((len(points), 4))
    planes[:, list(axes)] = n2 * outward[:, None]
    planes[:, 3] = d * outward
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    lo[list(axes)], hi[list(axes)] = points.min(0), points.max(0)
    return planes, lo, hi


def _part(*pieces: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The convex intersection of pieces (half-spaces [K,4], lo [3], hi [3]) as slabs [N,5] `lo <= n.x <= hi`
    (opposite planes paired, a lone plane gets lo = -inf, repeated planes dropped) and its bounding box
    (centre [3], half extents [3])."""
    planes = np.concatenate([piece[0] for piece in pieces])
    lo, hi = np.max([piece[1] for piece in pieces], 0), np.min([piece[2] for piece in pieces], 0)
    used = np.zeros(len(planes), dtype=bool)
    slabs = []
    for i, plane in enumerate(planes):
        if used[i]:
            continue
        used |= np.abs(planes - plane).max(1) < 1e-9
        opposite = np.nonzero(np.abs(planes[:, :3] + plane[:3]).max(1) < 1e-9)[0]
        used[opposite] = True
        slabs.append([*plane[:3], -planes[opposite[0], 3] if len(opposite) else -np.inf, plane[3]])
    return np.array(slabs), (lo + hi) / 2, (hi - lo) / 2


def _box_part(half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box `|x| <= half` [3] as `_part`: its 3 axis slabs [3,5], centre 0 [3], `half` [3]."""
    return _part(*(_range(k, -h, h) for k, h in enumerate(half)))


def _wheel(centre: np.ndarray, radius: float, x_range: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """A wheel as `_part`: the regular prism around the x axis through `centre` (z, y) with inner radius
    `radius` and a flat bottom side (standing on the road), over `x_range`."""
    angle = 2 * np.pi * (np.arange(_WHEEL_SIDES) + 0.5) / _WHEEL_SIDES
    rim = radius / np.cos(np.pi / _WHEEL_SIDES) * np.stack([np.sin(angle), np.cos(angle)], -1)
    return _part(_prism(centre + rim, (2, 1)), _range(0, *x_range))


def _car_parts(half: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """A random car filling the box `|x| <= half` [3] (y down, road at y = half[1], front at z = +half[2]):
    its parts (body, cabin, 4 wheels) as slabs [6,_PART_SLABS,5], their bounding boxes (centres [6,3],
    half extents [6,3]) and its paint trim [4] (belt line y, sill y, pillar z, lamps' top y).

    The body is raised above the road (ground clearance 0.30-0.38 m), its bonnet sloping down to the nose,
    its tail chamfered; the cabin on it is narrower (sloped sides), set back from the front, with sloped
    windscreen and rear window up to the roof; the wheels stand on the road, their outer faces 4 cm inside
    the body's sides.
    """
    hx, hy, hz = half
    length, height = 2 * hz, 2 * hy
    sill = hy - rng.uniform(0.30, 0.38)
    belt = hy - rng.uniform(0.58, 0.64) * height
    floor, base, roof = belt + 0.05, hx - 0.05, hx - 0.05 - rng.uniform(0.15, 0.22)
    front = hz - rng.uniform(0.24, 0.28) * length
    back = -hz + rng.uniform(0.14, 0.20) * length
    nose = belt + rng.uniform(0.16, 0.24)  # the bonnet slopes down from the windscreen to the nose
    zy = [(-hz, sill), (hz, sill), (hz, nose), (front, belt), (-hz + 0.2, belt), (-hz, belt + 0.08)]
    body = _part(_prism(np.array(zy), (2, 1)), _range(0, -hx, hx))
    side = [(-base, floor), (base, floor), (roof, -hy), (-roof, -hy)]
    ends = [(back, floor), (front, floor), (front - rng.uniform(0.6, 0.8), -hy), (back + rng.uniform(0.3, 0.5), -hy)]
    cabin = _part(_prism(np.array(side), (0, 1)), _prism(np.array(ends), (2, 1)))

    radius, tyre = rng.uniform(0.30, 0.34), rng.uniform(0.19, 0.23)
    axles = (hz - rng.uniform(0.18, 0.22) * length, -hz + rng.uniform(0.20, 0.25) * length)
    tyres = ((-hx + 0.04, -hx + 0.04 + tyre), (hx - 0.04 - tyre, hx - 0.04))
    wheels = [_wheel(np.array([z, hy - radius]), radius, x) for z in axles for x in tyres]
    parts = [body, cabin, *wheels]
    slabs = np.stack([np.concatenate([p[0], np.tile(_NO_SLAB, (_PART_SLABS - len(p[0]), 1))]) for p in parts])
    boxes = np.array([p[1:] for p in parts])  # [6,2,3]
    return slabs, boxes[:, 0], boxes[:, 1], np.array([belt, sill, (front + back) / 2, nose + 0.02])


def _clear_of(xz: np.ndarray, half: np.ndarray, poses: np.ndarray, other: np.ndarray) -> bool:
    """Whether a car heading along z at `xz` ([2], or [T,2] frame by frame; half extents [3]) keeps 0.3 m
    clear of a car driving with `poses` [T,4,4] (half extents `other` [3]), whose footprint widens with its
    heading."""
    dx = np.abs(poses[:, 0, 3] - xz[..., 0]) - half[0] - other[0] - np.abs(poses[:, 0, 2]) * other[2]
    dz = np.abs(poses[:, 2, 3] - xz[..., 1]) - half[2] - other[2]
    return bool((np.maximum(dx, dz) > 0.3).all())


def _cars(
    num_frames: int, cam: np.ndarray, opt: WorldOptions, rng: np.random.Generator, shapes: np.random.Generator
) -> list[tuple]:
    """Moving cars then parked cars: (half extents[3], `_car_parts`..., colour[3], moving, poses[T,4,4]);
    `shapes` draws the car shapes, so that the layout drawn from `rng` does not depend on them."""
    h, lane = opt.camera_height, opt.lane_width
    T, span = num_frames, max(num_frames - 1, 1)
    cam_speed = cam[-1, 2, 3] / span if num_frames > 1 else opt.speed
    cars = []

    def new_half() -> np.ndarray:
        return np.array([rng.uniform(1.7, 1.95), rng.uniform(1.4, 1.7), rng.uniform(3.8, 4.8)]) / 2

    def add(half: np.ndarray, moving: bool, poses: np.ndarray) -> None:
        cars.append((half, *_car_parts(half, shapes), _car_colour(rng), moving, poses))

    for k in range(opt.moving_cars):
        half = new_half()
        kind, rank = k % 3, k // 3
        if kind == 0:  # lead car in the camera's lane, staying 7-40 m ahead
            gap = rng.uniform(10.0, 20.0) + 15.0 * rank
            rel = np.clip(rng.uniform(-0.3, 0.3), (7.0 - gap) / span, (40.0 - gap) / span)
            poses = _drive(np.array([lane / 2, h - half[1], gap]), 0.0, max(cam_speed + rel, 0.2), 0.0, T)
        elif kind == 1:  # oncoming car in the other lane, passing near the end of the sequence
            speed = rng.uniform(*opt.car_speed)
            z_start = min(8.0 + (speed + cam_speed) * rng.uniform(0.6, 1.0) * span, 70.0) + 20.0 * rank
            poses = _drive(np.array([-lane / 2, h - half[1], z_start]), np.pi, speed, 0.0, T)
            oncoming = (z_start, speed)
        else:  # oncoming car beyond that one (which partly hides it), never catching up with it, turning off
            rate = rng.uniform(opt.turn_rate / 3, opt.turn_rate)
            side = rng.choice([-1.0, 1.0])  # +1 turns to its right (to our left)
            start = np.array([-lane / 2, h - half[1], oncoming[0] + rng.uniform(15.0, 30.0)])
            speed = min(rng.uniform(*opt.car_speed), oncoming[1])
            for side in (side, -side):  # the other way if it would meet a car
                room = lane + 2.0 - half[0] - 0.3 + side * start[0]  # to the kerb on that side
                poses = _drive(start, np.pi, speed, side * min(rate, 2 * room / (speed * span**2)), T)
                if all(_clear_of(c[-1][:, [0, 2], 3], c[0], poses, half) for c in cars):
                    break
        add(half, True, poses)

    taken: list[tuple[float, float, float]] = []
    paths = [(c[-1], c[0]) for c in cars]  # moving cars: poses [T,4,4], half extents [3]
    for _ in range(opt.parked_cars):
        half = new_half()
        for _try in range(50):
            side = rng.choice([-1.0, 1.0])
            z = rng.uniform(4.0, cam[-1, 2, 3] + 50.0)
            apart = all(s != side or abs(z - z2) > half[2] + l2 + 0.8 for s, z2, l2 in taken)
            if apart and all(_clear_of(np.array([side * (lane + 1.0), z]), half, *path) for path in paths):
                break
        else:
            continue
        taken.append((side, z, half[2]))
        yaw = (0.0 if side > 0 else np.pi) + rng.normal(0, 0.03)
        centre = np.array([side * (lane + 1.0 + rng.normal(0, 0.1)), h - half[1], z])
        poses = np.repeat(_yaw_pose(np.array(yaw), centre)[None], T, 0)
        add(half, False, poses)
    return cars


def _sky_plane(camera_z: np.ndarray, distance: float) -> float:
    """World z of the sky plane: `distance` ahead of the middle camera, but at most 92 m ahead of the first
    (so that no frame of a short sequence sees sky beyond 100 m, the networks' max depth) and at least
    40 m ahead of the last (long sequences see a deeper sky)."""
    z = min(camera_z[len(camera_z) // 2] + distance, camera_z[0] + 92.0)
    return float(max(z, camera_z[-1] + 40.0))


def _build_world(
    num_frames: int, cam: np.ndarray, opt: WorldOptions, rng: np.random.Generator, shapes: np.random.Generator
) -> _World:
    """Lay out the street around the camera path (car shapes drawn from `shapes`)."""
    sky_z = _sky_plane(cam[:, 2, 3], opt.sky_distance)
    statics = _static_boxes((-15.0, sky_z), opt, rng)
    cars = _cars(num_frames, cam, opt, rng, shapes)
    lo = np.array([b[0] for b in statics])
    hi = np.array([b[1] for b in statics])
    f32 = torch.float32
    M = len(cars)
    columns = list(zip(*cars)) if cars else [()] * 8

    def stacked(i: int, *shape: int) -> torch.Tensor:
        return torch.tensor(np.array(columns[i]).reshape(M, *shape), dtype=f32)

    return _World(
        road_y=opt.camera_height,
        sky_z=float(sky_z),
        static_centre=torch.tensor((lo + hi) / 2, dtype=f32),
        static_half=torch.tensor((hi - lo) / 2, dtype=f32),
        static_slabs=torch.tensor(np.array([_box_part(h)[0] for h in (hi - lo) / 2]), dtype=f32),
        static_material=torch.tensor([b[2] for b in statics]),
        static_colour=torch.tensor(np.array([b[3] for b in statics]), dtype=f32),
        static_offset=torch.tensor([b[4] for b in statics], dtype=f32),
        car_half=stacked(0, 3),
        car_slabs=stacked(1, 6, _PART_SLABS, 5),
        car_part_centre=stacked(2, 6, 3),
        car_part_half=stacked(3, 6, 3),
        car_trim=stacked(4, 4),
        car_colour=stacked(5, 3),
        car_moving=torch.tensor(columns[6], dtype=torch.bool),
        car_poses=np.stack(columns[7], 1) if cars else np.zeros((num_frames, 0, 4, 4)),
        lane_width=opt.lane_width,
    )


# ----------------------------------------------------------------------------------------------
# Ray casting
# ----------------------------------------------------------------------------------------------


def _rotate_y_inv(vec: torch.Tensor, cos: torch.Tensor | float, sin: torch.Tensor | float) -> torch.Tensor:
    """`R_y(yaw)^T @ vec` for vec [...,3] and cos/sin broadcastable to [...] (world -> box frame)."""
    x, y, z = vec.unbind(-1)
    x_new = cos * x - sin * z
    return torch.stack([x_new, y.expand_as(x_new), sin * x + cos * z], -1)


_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_BOX_EDGES = np.array(
    [(i, j) for i in range(8) for j in range(i + 1, 8) if np.abs(_CORNER_SIGNS[i] - _CORNER_SIGNS[j]).sum() == 2]
)


def _screen_rects(
    centre: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    world_to_cam: np.ndarray,
    K: np.ndarray,
    size: tuple[int, int],
) -> np.ndarray:
    """Pixel rectangles [N,4] (v0, v1, u0, u1), half-open, holding each box's image (empty when unseen).

    The box is clipped by the plane z = _NEAR (its corners in front plus its edges' crossings), then
    projected; only pixels inside the rectangle can hit the box, so only they are tested.
    """
    near = _NEAR
    corners = _CORNER_SIGNS[None] * half[:, None]  # [N,8,3] box frame
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x, y, z = corners[..., 0], corners[..., 1], corners[..., 2]
    world = np.stack([c * x + s * z, y, -s * x + c * z], -1) + centre[:, None]
    cam = world @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    a, b = cam[:, _BOX_EDGES[:, 0]], cam[:, _BOX_EDGES[:, 1]]  # [N,12,3]
    crossing = (a[..., 2] - near) * (b[..., 2] - near) < 0
    w = np.where(crossing, (near - a[..., 2]) / np.where(crossing, b[..., 2] - a[..., 2], 1.0), 0.0)
    points = np.concatenate([cam, a + w[..., None] * (b - a)], 1)  # [N,20,3]
    ok = np.concatenate([cam[..., 2] > near, crossing], 1)
    z = np.maximum(points[..., 2], near)
    u = K[0, 0] * points[..., 0] / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    big = 1e9
    u_lo, u_hi = np.where(ok, u, big).min(1), np.where(ok, u, -big).max(1)
    v_lo, v_hi = np.where(ok, v, big).min(1), np.where(ok, v, -big).max(1)
    rects = np.stack([np.floor(v_lo), np.floor(v_hi) + 2, np.floor(u_lo), np.floor(u_hi) + 2], -1)  # 1 px margin
    rects = np.clip(rects, 0, [size[0], size[0], size[1], size[1]]).astype(np.int64)
    rects[~ok.any(1)] = 0
    return rects


def _slabs(origin: torch.Tensor, dirs: torch.Tensor, slabs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray / convex polyhedron `lo <= n.x <= hi` for all its slabs, the slab method with any slab normals:
    origin [3], dirs [...,3], slabs [K,5] (n, lo, hi) -> (t [...], slab of the entry face [...]).

    The ray is inside slab k for t between `(lo - n.o) / n.d` and `(hi - n.o) / n.d`; it meets the polyhedron
    where all these intervals overlap, entering at the largest entry value. A lone half-space has lo = -inf.
    `t` is +inf where the ray misses the polyhedron or starts inside it.
    """
    n = slabs[:, :3]
    speed = dirs @ n.T  # [...,K]
    speed = torch.where(speed.abs() < 1e-12, torch.full_like(speed, 1e-12), speed)
    gap = n @ origin
    t1 = (slabs[:, 3] - gap) / speed
    t2 = (slabs[:, 4] - gap) / speed
    t_near, k = torch.minimum(t1, t2).max(-1)
    t_far = torch.maximum(t1, t2).amin(-1)
    hit = (t_near <= t_far) & (t_near > _EPS)
    return torch.where(hit, t_near, torch.full_like(t_near, math.inf)), k


@dataclass
class _Hits:
    """Nearest hit per pixel of one frame (P = H*W pixels)."""

    depth: torch.Tensor  # [P]
    kind: torch.Tensor  # [P] ROAD, SKY or BOX
    box: torch.Tensor  # [P] index into static boxes then cars (for kind BOX)
    part: torch.Tensor  # [P] part of the car (body, cabin, wheels), 0 on static boxes
    normal: torch.Tensor  # [P,3] outward unit normal of the hit face (world)
    point: torch.Tensor  # [P,3] world point


def _pixel_grid(height: int, width: int) -> torch.Tensor:
    """Pixel centres (u, v) as [2,H,W] float32."""
    v, u = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    return torch.stack([u, v]).float()


@dataclass
class _Pieces:
    """The convex pieces of one frame: static boxes, then the 6 parts of every car (N pieces)."""

    frame: np.ndarray  # [N,3] world origin of the piece's frame (box centre, car centre)
    rotation: np.ndarray  # [N,3,3] world-from-frame rotation (a yaw)
    yaw: np.ndarray  # [N]
    centre: np.ndarray  # [N,3] world centre of the piece's bounding box
    half: np.ndarray  # [N,3] its half extents (in the piece's frame)
    slabs: list[torch.Tensor]  # N x [K,5] in the piece's frame
    normals: torch.Tensor  # [N,_PART_SLABS,3] slab normals in world coordinates
    owner: torch.Tensor  # [N] index into static boxes then cars
    part: torch.Tensor  # [N] part of the car, 0 for static boxes


def _pieces(world: _World, poses: np.ndarray) -> _Pieces:
    """Every convex piece of the world with the cars at `poses` [M,4,4]."""
    S, (M, Q) = world.static_centre.shape[0], world.car_slabs.shape[:2]
    static_centre = world.static_centre.double().numpy()
    rotation = np.concatenate([np.tile(np.eye(3), (S, 1, 1)), np.repeat(poses[:, :3, :3], Q, 0)])
    frame = np.concatenate([static_centre, np.repeat(poses[:, :3, 3], Q, 0)])
    offset = np.concatenate([np.zeros((S, 3)), world.car_part_centre.double().numpy().reshape(-1, 3)])
    normals = torch.zeros(S + M * Q, _PART_SLABS, 3, dtype=torch.float64)
    normals[:S, :3] = world.static_slabs[..., :3].double()
    normals[S:] = world.car_slabs[..., :3].reshape(M * Q, _PART_SLABS, 3).double()
    return _Pieces(
        frame=frame,
        rotation=rotation,
        yaw=np.arctan2(rotation[:, 0, 2], rotation[:, 0, 0]),
        centre=frame + (rotation @ offset[..., None])[..., 0],
        half=np.concatenate([world.static_half.numpy(), world.car_part_half.numpy().reshape(-1, 3)]),
        slabs=[*world.static_slabs, *world.car_slabs.reshape(M * Q, _PART_SLABS, 5)],
        normals=(torch.from_numpy(rotation)[:, None] @ normals[..., None])[..., 0].float(),
        owner=torch.cat([torch.arange(S), S + torch.arange(M).repeat_interleave(Q)]),
        part=torch.cat([torch.zeros(S, dtype=torch.long), torch.arange(Q).repeat(M)]),
    )


def _cast(
    world: _World, frame: int, cam_to_world: np.ndarray, K: torch.Tensor, height: int, width: int
) -> tuple[_Hits, torch.Tensor, torch.Tensor]:
    """Cast the ray of every pixel centre; returns hits, ray directions [P,3] and car poses [M,4,4] (world)."""
    pix = torch.cat([_pixel_grid(height, width), torch.ones(1, height, width)]).permute(1, 2, 0)
    R_cw = torch.tensor(cam_to_world[:3, :3], dtype=torch.float32)
    dirs = pix @ (R_cw @ torch.linalg.inv(K)).T  # [H,W,3], camera z component 1
    origin = torch.tensor(cam_to_world[:3, 3], dtype=torch.float32)

    poses = world.car_poses[frame]
    pieces = _pieces(world, poses)
    world_to_cam = np.linalg.inv(cam_to_world)
    rects = _screen_rects(pieces.centre, pieces.yaw, pieces.half, world_to_cam, K.double().numpy(), (height, width))
    origins = torch.tensor(((cam_to_world[:3, 3] - pieces.frame)[:, None] @ pieces.rotation)[:, 0], dtype=torch.float32)
    rotation = torch.tensor(pieces.rotation, dtype=torch.float32)
    seen = np.nonzero((rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2]))[0].tolist()

    t_box = torch.full((height, width), math.inf)
    piece = torch.zeros(height, width, dtype=torch.long)
    slab = torch.zeros(height, width, dtype=torch.long)
    for n, (v0, v1, u0, u1) in zip(seen, rects[seen].tolist()):
        d = dirs[v0:v1, u0:u1]
        t, k = _slabs(origins[n], d if pieces.yaw[n] == 0.0 else d @ rotation[n], pieces.slabs[n])
        nearest, closer = t_box[v0:v1, u0:u1], t < t_box[v0:v1, u0:u1]
        torch.minimum(nearest, t, out=nearest)
        piece[v0:v1, u0:u1].masked_fill_(closer, n)
        slab[v0:v1, u0:u1].copy_(torch.where(closer, k, slab[v0:v1, u0:u1]))

    dirs, t_box, piece, slab = dirs.reshape(-1, 3), t_box.reshape(-1), piece.reshape(-1), slab.reshape(-1)
    inf = torch.full_like(t_box, math.inf)
    t_road = torch.where(dirs[:, 1] > 0, (world.road_y - origin[1]) / dirs[:, 1], inf)
    t_sky = torch.where(dirs[:, 2] > 0, (world.sky_z - origin[2]) / dirs[:, 2], inf)
    depth, kind = torch.stack([t_road, t_sky, t_box]).min(0)
    if not torch.isfinite(depth).all():
        raise RuntimeError("a camera ray left the world (camera yaw too large for the sky plane?)")
    planes = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # road, sky
    normal = torch.where((kind == BOX)[:, None], pieces.normals[piece, slab], planes[kind.clamp(max=SKY)])
    normal = torch.where((normal * dirs).sum(1, keepdim=True) > 0, -normal, normal)  # outward: against the ray
    point = origin + depth[:, None] * dirs
    hits = _Hits(depth, kind, box=pieces.owner[piece], part=pieces.part[piece], normal=normal, point=point)
    return hits, dirs, torch.tensor(poses, dtype=torch.float32)


# ----------------------------------------------------------------------------------------------
# Textures (box-filtered over the pixel footprint)
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _noise_corners() -> torch.Tensor:
    """Random lattice values in [0,1) on a 1024 x 1024 torus, as the 4 corners of every cell: [1024*1024, 4]
    holding v(i, j), v(i+1, j), v(i, j+1), v(i+1, j+1) for cell (i, j) at row i * 1024 + j."""
    v = np.random.default_rng(20210101).random((_NOISE_SIZE, _NOISE_SIZE), dtype=np.float32)
    corners = [np.roll(v, (-di, -dj), (0, 1)) for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1))]
    return torch.from_numpy(np.stack(corners, -1).reshape(-1, 4))


def _value_noise(s: torch.Tensor, r: torch.Tensor, seed: int) -> torch.Tensor:
    """Smooth value noise on the unit lattice (period 1024), values in [0,1]; `seed` shifts the lattice."""
    fs, fr = s.floor(), r.floor()
    a, b = s - fs, r - fr
    a, b = a * a * (3 - 2 * a), b * b * (3 - 2 * b)
    mask = _NOISE_SIZE - 1
    i = ((fs.long() + 397 * seed) & mask) * _NOISE_SIZE + ((fr.long() + 631 * seed) & mask)
    n00, n10, n01, n11 = _noise_corners().index_select(0, i).unbind(1)
    return torch.lerp(torch.lerp(n00, n10, a), torch.lerp(n01, n11, a), b)


def _fbm(
    s: torch.Tensor, r: torch.Tensor, footprint: torch.Tensor, wavelength: float, octaves: int, seed: int
) -> torch.Tensor:
    """Zero-mean multi-octave noise, amplitude halving with the wavelength; an octave fades out as its
    wavelength drops from 2 footprints to 1 (finer octaves are not evaluated)."""
    total = torch.zeros_like(s)
    amp = 1.0
    for k in range(octaves):
        lam = wavelength / 2**k
        fade = (lam / footprint - 1.0).clamp(0.0, 1.0)
        if s.numel() == 0 or fade.max() == 0:
            break
        total = total + amp * fade * (_value_noise(s / lam, r / lam, seed + 17 * k) - 0.5)
        amp *= 0.5
    return total


def _pulse(x: torch.Tensor, period: float, width: float, footprint: torch.Tensor) -> torch.Tensor:
    """Box-filtered indicator of `[0, width) + k * period` over `[x - f/2, x + f/2]`, exact."""
    x = x - torch.floor(x / period) * period
    f = footprint.clamp(min=1e-6)

    def integral(y: torch.Tensor) -> torch.Tensor:
        k = torch.floor(y / period)
        return k * width + (y - k * period).clamp(max=width)

    return ((integral(x + f / 2) - integral(x - f / 2)) / f).clamp(0.0, 1.0)


def _interval(x: torch.Tensor, lo, hi, footprint: torch.Tensor) -> torch.Tensor:
    """Box-filtered indicator of `[lo, hi)` (numbers or tensors like x) over `[x - f/2, x + f/2]`, exact."""
    f = footprint.clamp(min=1e-6)
    overlap = torch.minimum(x + f / 2, torch.as_tensor(hi)) - torch.maximum(x - f / 2, torch.as_tensor(lo))
    return (overlap / f).clamp(0.0, 1.0)


def _mix(a: torch.Tensor, b, w: torch.Tensor) -> torch.Tensor:
    """`a + w (b - a)` for colours a [P,3], b [P,3] or (r, g, b), weights w [P]."""
    return torch.lerp(a, torch.as_tensor(b, dtype=a.dtype).expand_as(a), w[:, None])


def _gray(value: torch.Tensor, tint: tuple[float, float, float]) -> torch.Tensor:
    """Colour [P,3] = value [P] times an RGB tint."""
    return value[:, None] * torch.tensor(tint)


@dataclass
class _Coords:
    """Texture coordinates (s, r) of hit points on their face and the pixel footprint along each, all [P]."""

    s: torch.Tensor
    r: torch.Tensor
    fs: torch.Tensor
    fr: torch.Tensor

    def __getitem__(self, index: torch.Tensor) -> _Coords:
        return _Coords(self.s[index], self.r[index], self.fs[index], self.fr[index])

    def noise(self, wavelength: float, octaves: int, seed: int) -> torch.Tensor:
        """`_fbm` at these points, filtered by the larger footprint."""
        return _fbm(self.s, self.r, torch.maximum(self.fs, self.fr), wavelength, octaves, seed)


def _road(c: _Coords, lane_width: float) -> torch.Tensor:
    """Asphalt (s = x, r = z) with a dashed centre line and solid lane edge lines."""
    colour = _gray(0.33 + 0.35 * c.noise(1.6, 6, seed=1) + 0.06 * c.noise(9.0, 2, seed=2), (0.97, 1.0, 1.04))
    centre = _interval(c.s, -0.075, 0.075, c.fs) * _pulse(c.r, 8.0, 3.0, c.fr)
    edges = sum(_interval(c.s, x - 0.06, x + 0.06, c.fs) for x in (-lane_width, lane_width))
    return _mix(colour, (0.88, 0.88, 0.84), (centre + edges).clamp(max=1.0))


def _sky(c: _Coords, road_y: float, sky_distance: float) -> torch.Tensor:
    """Sky plane (s = x, r = y): blue gradient with height, soft clouds."""
    up = ((road_y - c.r) / (0.3 * sky_distance)).clamp(0.0, 1.0)
    colour = _mix(torch.tensor([0.80, 0.86, 0.93]).expand(c.s.shape[0], 3), (0.33, 0.52, 0.84), up)
    cloud = (2.0 * c.noise(30.0, 4, seed=3) - 0.1).clamp(0.0, 1.0)
    return _mix(colour, (0.96, 0.96, 0.97), cloud)


def _sidewalk(c: _Coords, axis: torch.Tensor) -> torch.Tensor:
    """Paving tiles on the top face (s = x, r = z), concrete kerb on the side faces."""
    grain = c.noise(0.8, 5, seed=4)
    joints = 1 - (1 - _pulse(c.s, 0.6, 0.03, c.fs)) * (1 - _pulse(c.r, 0.6, 0.03, c.fr))
    tiles = _gray((0.56 + 0.2 * grain) * (1 - 0.35 * joints), (1.02, 1.0, 0.96))
    kerb = _gray(0.70 + 0.15 * grain, (1.0, 1.0, 1.0))
    return torch.where((axis == 1)[:, None], tiles, kerb)


def _facade(c: _Coords, colour: torch.Tensor, offset: torch.Tensor, road_y: float) -> torch.Tensor:
    """Building wall (s = along the wall, r = y): plaster noise, floor bands, a grid of dark glass windows."""
    height = road_y - c.r
    plaster = colour * (1 + 0.35 * c.noise(1.2, 5, seed=5))[:, None]
    plaster = plaster * (1 - 0.25 * _pulse(height, 3.0, 0.2, c.fr))[:, None]
    window = _pulse(c.s - offset, 2.6, 1.3, c.fs) * _pulse(height - 0.9, 3.0, 1.5, c.fr)
    glass = _gray(0.16 + 0.05 * c.noise(2.0, 1, seed=6), (0.8, 0.95, 1.25))
    return torch.lerp(plaster, glass, window[:, None])


def _car(
    c: _Coords, part: torch.Tensor, normal: torch.Tensor, axis: torch.Tensor, trim: torch.Tensor, half: torch.Tensor,
    colour: torch.Tensor,
) -> torch.Tensor:
    """Colour [P,3] of car hits (coords, part [P], normal [P,3] and texture axis [P] in the car's frame, the
    car's trim [P,4], half extents [P,3], paint [P,3]): paint with noise and a stripe on the body and the roof,
    lamps on the body's front and back faces, dark glass on the cabin's other faces below a painted roof rail
    (with a painted pillar on the sides), dark tyres."""
    belt, sill, pillar, lamp = trim.unbind(-1)
    upright = axis != 1  # r = y on these faces
    body = part == _BODY
    paint = colour * (1 + 0.45 * c.noise(0.6, 5, seed=7))[:, None]
    f = (c.r - belt) / (sill - belt)  # 0 at the belt line, 1 at the sill
    out = _mix(paint, (0.95, 0.95, 0.92), 0.7 * _interval(f, 0.25, 0.35, c.fr / (sill - belt)) * (body & upright))
    post = _interval(c.s, pillar - 0.07, pillar + 0.07, c.fs) * (axis == 0)
    rail = _interval(c.r, -half[:, 1], -half[:, 1] + 0.08, c.fr)
    glass = ((part == _CABIN) & upright) * (1 - post) * (1 - rail)
    out = _mix(out, (0.07, 0.09, 0.12), glass)
    out = _mix(out, (0.06, 0.06, 0.06), (part > _CABIN).float())
    hx = half[:, 0]
    lamps = _interval(c.s, -0.92 * hx, 0.92 * hx, c.fs) - _interval(c.s, -0.55 * hx, 0.55 * hx, c.fs)
    light = _interval(c.r, lamp, lamp + 0.12, c.fr) * lamps * (body & (normal[:, 2].abs() > 0.99))
    front = normal[:, 2:] > 0
    light_colour = torch.where(front, torch.tensor([1.0, 0.95, 0.75]), torch.tensor([0.85, 0.06, 0.05]))
    return torch.lerp(out, light_colour, light[:, None])


def _shade(
    world: _World, hits: _Hits, dirs: torch.Tensor, cam_to_world: torch.Tensor, K: torch.Tensor, car_poses: torch.Tensor
) -> torch.Tensor:
    """Colour [P,3] of every hit: surface coordinates, ray-differential footprints, materials."""
    P = dirs.shape[0]
    S = world.static_centre.shape[0]
    # surface frame: world for static surfaces, the car's own frame for cars
    X, d, n = hits.point.clone(), dirs.clone(), hits.normal.clone()
    du = (cam_to_world[:3, 0] / K[0, 0]).expand(P, 3).clone()
    dv = (cam_to_world[:3, 1] / K[1, 1]).expand(P, 3).clone()
    car = torch.nonzero((hits.kind == BOX) & (hits.box >= S))[:, 0]
    car_id = hits.box[car] - S
    if car.numel():
        pose = car_poses[car_id]
        cos, sin = pose[:, 0, 0], pose[:, 0, 2]
        X[car] = _rotate_y_inv(X[car] - pose[:, :3, 3], cos, sin)
        for vec in (d, du, dv, n):
            vec[car] = _rotate_y_inv(vec[car], cos, sin)
    # ray differentials on the plane of the hit face (normal n): dX = t (d' - d (n.d') / (n.d))
    n_d = (n * d).sum(1, keepdim=True)
    dXu = hits.depth[:, None] * (du - d * (n * du).sum(1, keepdim=True) / n_d)
    dXv = hits.depth[:, None] * (dv - d * (n * dv).sum(1, keepdim=True) / n_d)
    # texture axes (s, r): (x, z) on faces within 25 degrees of horizontal, else those of the upright plane
    # (x = const or z = const) the face is nearest to, so that r = y
    axis = torch.where(n[:, 1].abs() > 0.9, 1, torch.where(n[:, 2].abs() > n[:, 0].abs(), 2, 0))
    tangent = _TANGENTS[axis]
    s, r = X.gather(1, tangent).unbind(1)
    fs, fr = (dXu.gather(1, tangent).abs() + dXv.gather(1, tangent).abs()).unbind(1)
    coords = _Coords(s, r, fs, fr)

    rgb = torch.zeros(P, 3)
    static = hits.box.clamp(max=S - 1)
    material = torch.where((hits.kind == BOX) & (hits.box < S), world.static_material[static], -1)
    i = torch.nonzero(hits.kind == ROAD)[:, 0]
    rgb[i] = _road(coords[i], world.lane_width)
    i = torch.nonzero(hits.kind == SKY)[:, 0]
    rgb[i] = _sky(coords[i], world.road_y, world.sky_z - float(cam_to_world[2, 3]))
    i = torch.nonzero(material == SIDEWALK)[:, 0]
    rgb[i] = _sidewalk(coords[i], axis[i])
    i = torch.nonzero(material == FACADE)[:, 0]
    rgb[i] = _facade(coords[i], world.static_colour[static[i]], world.static_offset[static[i]], world.road_y)
    if car.numel():
        surface = (hits.part[car], n[car], axis[car])
        rgb[car] = _car(coords[car], *surface, world.car_trim[car_id], world.car_half[car_id], world.car_colour[car_id])
    return rgb.clamp(0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Ground truth
# ----------------------------------------------------------------------------------------------


def _boxes_from_mask(
    instance: torch.Tensor, num_objects: int, min_pixels: int, min_size: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tight half-open boxes of the object ids with at least `min_pixels` pixels and both sides at least
    `min_size`: instance [H,W] -> (boxes [N,4], ids [N])."""
    H, W = instance.shape
    ids = instance.reshape(-1)
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    u, v = u.reshape(-1), v.reshape(-1)
    n = num_objects + 1
    count = torch.bincount(ids, minlength=n)
    lo_u = torch.full((n,), W).scatter_reduce(0, ids, u, "amin")
    hi_u = torch.full((n,), -1).scatter_reduce(0, ids, u, "amax")
    lo_v = torch.full((n,), H).scatter_reduce(0, ids, v, "amin")
    hi_v = torch.full((n,), -1).scatter_reduce(0, ids, v, "amax")
    big = (count >= min_pixels) & (hi_u - lo_u + 1 >= min_size) & (hi_v - lo_v + 1 >= min_size)
    keep = torch.nonzero(big[1:])[:, 0] + 1
    boxes = torch.stack([lo_u[keep], lo_v[keep], hi_u[keep] + 1, hi_v[keep] + 1], -1).float()
    return boxes, keep


def _motion_to_next(world: _World, frame: int, hits: _Hits, instance: torch.Tensor) -> torch.Tensor:
    """World positions [P,3] at frame t+1 of the points hit at frame t (moving cars carry theirs along)."""
    moved = hits.point.clone()
    if world.car_poses.shape[1] == 0:
        return moved
    step = world.car_poses[frame + 1] @ np.linalg.inv(world.car_poses[frame])  # [M,4,4]
    step = torch.tensor(step, dtype=torch.float32)
    sel = instance > 0
    sel[sel.clone()] = world.car_moving[instance[sel] - 1]
    M = step[instance[sel] - 1]
    moved[sel] = (M[:, :3, :3] @ hits.point[sel][:, :, None])[:, :, 0] + M[:, :3, 3]
    return moved


def _flow_and_residual(
    point: torch.Tensor, moved: torch.Tensor, next_cam_to_world: torch.Tensor, K: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flow [2,H,W] (the moved point projected into camera t+1), its validity [1,H,W] (the point is in front
    of camera t+1; elsewhere flow = 0) and the residual [3,H,W] (the point's displacement in camera t+1)."""
    R_wc = next_cam_to_world[:3, :3].T
    X_next = (moved - next_cam_to_world[:3, 3]) @ R_wc.T
    valid = X_next[:, 2] > _NEAR
    uv = (X_next[:, :2] / X_next[:, 2:].clamp(min=_NEAR)) @ K[:2, :2].T + K[:2, 2]
    grid = _pixel_grid(height, width)
    flow = torch.where(valid[:, None], uv, grid.reshape(2, -1).T).T.reshape(2, height, width) - grid
    residual = ((moved - point) @ R_wc.T).T.reshape(3, height, width)
    return flow, valid.reshape(1, height, width), residual


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def _options(options: dict) -> WorldOptions:
    """Validate `**options` against `WorldOptions`."""
    names = {f.name for f in fields(WorldOptions)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise TypeError(f"unknown synthetic-world option(s) {unknown}; known: {sorted(names)}")
    return WorldOptions(**options)


@torch.no_grad()
def render_sequence(num_frames: int, height: int, width: int, seed: int = 0, **options) -> SyntheticSequence:
    """Render `num_frames` frames of `height` x `width` of a street generated from `seed`.

    `options` are the fields of `WorldOptions` (camera_height, speed, weave, weave_period, lane_width,
    parked_cars, moving_cars, car_speed, turn_rate, sky_distance, min_box_pixels, min_box_size).
    """
    if num_frames < 1 or height < 2 or width < 2:
        raise ValueError(f"need num_frames >= 1 and at least 2x2 pixels, got {num_frames} frames of {height}x{width}")
    opt = _options(options)
    rng = np.random.default_rng(seed)
    shapes = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    cam = _camera_trajectory(num_frames, opt, rng)
    world = _build_world(num_frames, cam, opt, rng, shapes)
    K = kitti_intrinsics(height, width)
    cam_to_world = torch.tensor(cam, dtype=torch.float32)
    M = world.car_half.shape[0]
    S = world.static_centre.shape[0]

    images, depths, instances, boxes, box_ids, flows, flow_valid, residuals = [], [], [], [], [], [], [], []
    previous = None
    for t in range(num_frames):
        hits, dirs, car_poses = _cast(world, t, cam[t], K, height, width)
        instance = torch.where((hits.kind == BOX) & (hits.box >= S), hits.box - S + 1, 0)
        images.append(_shade(world, hits, dirs, cam_to_world[t], K, car_poses).T.reshape(3, height, width))
        depths.append(hits.depth.reshape(1, height, width))
        instances.append(instance.reshape(1, height, width))
        b, ids = _boxes_from_mask(instance.reshape(height, width), M, opt.min_box_pixels, opt.min_box_size)
        boxes.append(b)
        box_ids.append(ids)
        if previous is not None:
            moved = _motion_to_next(world, t - 1, *previous)
            flow, valid, residual = _flow_and_residual(previous[0].point, moved, cam_to_world[t], K, height, width)
            flows.append(flow)
            flow_valid.append(valid)
            residuals.append(residual)
        previous = (hits, instance)

    instance_masks = torch.stack(instances)
    moving_ids = torch.cat([torch.zeros(1, dtype=torch.bool), world.car_moving])
    return SyntheticSequence(
        images=torch.stack(images),
        depth=torch.stack(depths),
        K=K,
        cam_to_world=cam_to_world,
        instance_masks=instance_masks,
        moving_masks=moving_ids[instance_masks],
        boxes=boxes,
        box_ids=box_ids,
        moving={m + 1: bool(world.car_moving[m]) for m in range(M)},
        object_poses=torch.tensor(world.car_poses, dtype=torch.float32),
        object_sizes=2 * world.car_half,
        object_parts=world.car_slabs,
        flow=torch.stack(flows) if flows else torch.zeros(0, 2, height, width),
        flow_valid=torch.stack(flow_valid) if flows else torch.zeros(0, 1, height, width, dtype=torch.bool),
        residual=torch.stack(residuals) if residuals else torch.zeros(0, 3, height, width),
    )


def box_alone_iou(instance: torch.Tensor, boxes: torch.Tensor, box_ids: torch.Tensor) -> torch.Tensor:
    """IoU [N] of the "box alone" segmentation (every pixel of the half-open box) against the mask of the
    box's car: instance [H,W] (car ids), boxes [N,4] (x1, y1, x2, y2), box_ids [N]."""
    H, W = instance.shape
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    x1, y1, x2, y2 = boxes[:, :, None, None].unbind(1)
    inside = (u >= x1) & (u < x2) & (v >= y1) & (v < y2)  # [N,H,W]
    mask = instance == box_ids[:, None, None]
    return (inside & mask).sum((1, 2)) / (inside | mask).sum((1, 2)).clamp(min=1)


def box_fill(seq: SyntheticSequence, max_margin: float = 0.1, seed: int = 0) -> dict:
    """Mean box-alone IoU over the moving cars' boxes of every frame: `tight` for the tight boxes (visible
    pixels / box area), `margin` for the boxes widened by the paper's random margin of up to `max_margin`
    (`boxes.add_random_margin`, drawn from a torch generator seeded with `seed`), and the number of `boxes`
    (the means are nan without any)."""
    H, W = seq.images.shape[-2:]
    generator = torch.Generator().manual_seed(seed)
    tight, margin = [], []
    for instance, boxes, ids in zip(seq.instance_masks[:, 0], seq.boxes, seq.box_ids):
        moving = torch.tensor([seq.moving[int(i)] for i in ids], dtype=torch.bool)
        boxes, ids = boxes[moving], ids[moving]
        tight.append(box_alone_iou(instance, boxes, ids))
        wide = add_random_margin(boxes, max_margin, W, H, generator=generator) if len(boxes) else boxes
        margin.append(box_alone_iou(instance, wide, ids))
    tight, margin = torch.cat(tight), torch.cat(margin)
    return {"tight": float(tight.mean()), "margin": float(margin.mean()), "boxes": len(tight)}


def write_sequence(seq_dir: Path, seq: SyntheticSequence, gt_dtype: str = "float32") -> None:
    """Write one rendered sequence in the prepared format (DESIGN §5) with its ground truth.

    `gt/<frame>.npz` holds `depth`, `instance`, `moving` and, for t < T-1, `flow`, `flow_valid` and
    `residual`; `gt_dtype` is the float type of depth, flow and residual ("float32" or "float16").
    """
    if gt_dtype not in ("float32", "float16"):
        raise ValueError(f"gt_dtype must be 'float32' or 'float16', got {gt_dtype!r}")
    seq_dir = Path(seq_dir)
    T = seq.images.shape[0]
    fmt.write_intrinsics(seq_dir, seq.K.numpy())
    fmt.write_poses(seq_dir, seq.cam_to_world.double().numpy())
    for t in range(T):
        fmt.write_image(seq_dir / f"{fmt.frame_name(t)}.png", seq.images[t].permute(1, 2, 0).numpy())
        fmt.write_boxes(seq_dir, t, seq.boxes[t].numpy())
        gt = {
            "depth": seq.depth[t, 0].numpy().astype(gt_dtype),
            "instance": seq.instance_masks[t, 0].numpy().astype(np.int32),
            "moving": seq.moving_masks[t, 0].numpy(),
        }
        if t < T - 1:
            gt["flow"] = seq.flow[t].numpy().astype(gt_dtype)
            if not np.isfinite(gt["flow"]).all():
                raise ValueError(f"flow of frame {t} exceeds the {gt_dtype} range; write with gt_dtype='float32'")
            gt["flow_valid"] = seq.flow_valid[t, 0].numpy()
            gt["residual"] = seq.residual[t].numpy().astype(gt_dtype)
        fmt.write_gt(seq_dir, t, **gt)


def sequence_seed(seed: int, index: int) -> int:
    """Seed of sequence `index` of the dataset written by `write_dataset(..., seed)`."""
    return seed * 1000 + index


def sequence_names(seed: int, num_sequences: int) -> list[str]:
    """Folder names of the sequences `write_dataset(..., seed)` writes, in order (`synth_<seed>_<index>`)."""
    return [f"synth_{seed:04d}_{i:03d}" for i in range(num_sequences)]


def write_dataset(
    root: Path,
    num_sequences: int,
    num_frames: int,
    height: int,
    width: int,
    seed: int = 0,
    gt_dtype: str = "float32",
    progress: bool = True,
    **options,
) -> list[str]:
    """Render `num_sequences` sequences into `root` (prepared format) with train.txt / val.txt; returns their names.

    Sequence i uses `sequence_seed(seed, i)`; the last fifth (at least one when there are two or more) is val.
    """
    if num_sequences < 1:
        raise ValueError(f"num_sequences must be >= 1, got {num_sequences}")
    root = Path(root)
    names = sequence_names(seed, num_sequences)
    for i, name in enumerate(tqdm(names, desc="synthetic sequences", disable=not progress)):
        seq = render_sequence(num_frames, height, width, sequence_seed(seed, i), **options)
        write_sequence(root / name, seq, gt_dtype=gt_dtype)
    num_val = max(num_sequences // 5, 1) if num_sequences > 1 else 0
    fmt.write_split(root, "train", names[: num_sequences - num_val])
    fmt.write_split(root, "val", names[num_sequences - num_val :])
    return names


def write_splits(root: Path, splits: Mapping[str, tuple[int, int, int]], height: int, width: int) -> Path:
    """Render each split `{name: (num_sequences, num_frames, seed)}` into `root` and list it in `name`.txt -> root.

    Nothing is rendered when every split file exists already (a second call reuses the streets), and then each must
    list the streets its triple names, or ValueError (a folder written for other splits, e.g. by an earlier version
    of this function, which left `write_dataset`'s own `train.txt` in place). Splits with the same triple share
    their sequences (e.g. the same streets as "train" and "val"). Seeds must differ between splits of different
    triples, or their sequence names clash.
    """
    root = Path(root)
    if all((root / f"{name}.txt").is_file() for name in splits):
        for name, (count, _, seed) in splits.items():
            listed = fmt.read_split(root, name)
            if listed != sequence_names(seed, count):
                raise ValueError(
                    f"{root / f'{name}.txt'} lists {len(listed)} sequences ({', '.join(listed[:2])}, ...), not the "
                    f"{count} streets of seed {seed} of the split {name!r}: write into a new folder, or remove {root}"
                )
        return root
    rendered: dict[tuple[int, int, int], list[str]] = {}
    for spec in dict.fromkeys(tuple(v) for v in splits.values()):
        rendered[spec] = write_dataset(root, spec[0], spec[1], height, width, seed=spec[2], progress=False)
    for name, spec in splits.items():  # after all rendering: write_dataset writes its own train.txt / val.txt
        fmt.write_split(root, name, rendered[tuple(spec)])
    return root


def _synth_command(args: argparse.Namespace) -> int:
    size = (args.sequences, args.frames, args.height, args.width)
    with staged_folder(Path(args.out), args.overwrite) as out:  # a non-empty --out only with --overwrite
        names = write_dataset(out, *size, args.seed, gt_dtype=args.gt_dtype, progress=not args.no_progress)
    print(f"wrote {len(names)} sequences of {args.frames} frames ({args.width}x{args.height}) to {args.out}")
    return 0


def register(subparsers) -> None:
    """Add `dacsac-lite synth`."""
    p = subparsers.add_parser("synth", help="render a synthetic driving dataset with ground truth")
    p.add_argument("--out", required=True, help="output folder (prepared-sequence format; new or empty)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out (once the new one is complete)")
    p.add_argument("--sequences", type=positive_int, default=8, help="number of sequences")
    p.add_argument("--frames", type=positive_int, default=20, help="frames per sequence")
    p.add_argument("--height", type=positive_int, default=128)
    p.add_argument("--width", type=positive_int, default=416)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--gt-dtype", choices=["float32", "float16"], default="float32", help="float type of depth/flow/residual files"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_synth_command)
