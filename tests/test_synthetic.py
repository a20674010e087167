"""The synthetic world against hand-derived geometry: plane and car-part depths, flow, residual, boxes,
box fill, occlusion, files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dacsac_lite import cli
from dacsac_lite.data import format as fmt
from dacsac_lite.data.synthetic import (
    KITTI_CENTRE,
    KITTI_FOCAL,
    box_alone_iou,
    box_fill,
    kitti_intrinsics,
    render_sequence,
    sequence_seed,
    write_dataset,
    write_splits,
)
from dacsac_lite.geometry import inverse_warp, invert_pose

H, W = 48, 160


@pytest.fixture(scope="module")
def seq():
    return render_sequence(4, H, W, seed=3)


@pytest.fixture(scope="module")
def big():
    """KITTI-like size, for the photometric checks (bilinear warping needs some resolution)."""
    return render_sequence(4, 128, 416, seed=1)


def pixel_grid(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    v, u = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    return u.double(), v.double()


def test_intrinsics_are_kitti_scaled():
    K = kitti_intrinsics(375, 1242)
    assert K[0, 0] == pytest.approx(KITTI_FOCAL) and K[1, 1] == pytest.approx(KITTI_FOCAL)
    assert (K[0, 2], K[1, 2]) == (pytest.approx(KITTI_CENTRE[0]), pytest.approx(KITTI_CENTRE[1]))
    K = kitti_intrinsics(128, 416)
    assert K[0, 0] == pytest.approx(721.5377 * 416 / 1242, rel=1e-6)
    assert K[1, 1] == pytest.approx(721.5377 * 128 / 375, rel=1e-6)
    assert K[1, 2] == pytest.approx(172.854 * 128 / 375, rel=1e-6)


def test_shapes_types_and_ranges(seq):
    T = 4
    assert seq.images.shape == (T, 3, H, W) and seq.images.dtype == torch.float32
    assert 0.0 <= seq.images.min() and seq.images.max() <= 1.0
    assert seq.depth.shape == (T, 1, H, W) and (seq.depth > 0).all()
    assert seq.K.shape == (3, 3) and seq.cam_to_world.shape == (T, 4, 4)
    assert seq.instance_masks.shape == (T, 1, H, W) and seq.instance_masks.dtype == torch.int64
    assert seq.moving_masks.shape == (T, 1, H, W) and seq.moving_masks.dtype == torch.bool
    assert seq.flow.shape == (T - 1, 2, H, W) and seq.residual.shape == (T - 1, 3, H, W)
    assert seq.flow_valid.shape == (T - 1, 1, H, W) and seq.flow_valid.dtype == torch.bool
    assert len(seq.boxes) == T and all(b.shape[1] == 4 and b.dtype == torch.float32 for b in seq.boxes)
    M = len(seq.moving)
    assert seq.object_poses.shape == (T, M, 4, 4) and seq.object_sizes.shape == (M, 3)
    assert seq.object_parts.shape == (M, 6, 7, 5)  # body, cabin, 4 wheels; a 12-sided wheel has 7 slabs
    assert sum(seq.moving.values()) == 3  # default: 3 moving cars
    assert seq.depth.max() < 100.0  # the sky is far but below the networks' max depth


def test_camera_motion_is_kitti_like(seq):
    steps = seq.cam_to_world[1:, :3, 3] - seq.cam_to_world[:-1, :3, 3]
    assert torch.allclose(steps.norm(dim=1), torch.full((3,), 1.0), atol=0.12)  # about 1 m per frame
    yaw = torch.atan2(seq.cam_to_world[:, 0, 2], seq.cam_to_world[:, 0, 0])
    assert yaw.abs().max() < 0.15 and (yaw[1:] - yaw[:-1]).abs().max() < 0.03
    assert torch.allclose(seq.cam_to_world[:, 1, 3], torch.zeros(4))  # constant height: no pitch, no bump


def test_road_depth_is_plane_geometry():
    """On an empty street, a pixel below the horizon near the centre sees the road: depth = h fy / (v - cy)."""
    s = render_sequence(2, H, W, seed=0, parked_cars=0, moving_cars=0, camera_height=1.5)
    fy, cy = float(s.K[1, 1]), float(s.K[1, 2])
    u, v = pixel_grid(H, W)
    expected = 1.5 * fy / (v - cy)
    rows = slice(H - 6, H)
    cols = slice(W // 2 - 10, W // 2 + 10)
    got = s.depth[:, 0, rows, cols].double()
    assert torch.allclose(got, expected[rows, cols].expand_as(got), rtol=1e-5)


def test_sky_depth_is_plane_geometry():
    """The top centre pixel looks down the street at the sky plane z = z_mid + sky_distance (world)."""
    s = render_sequence(5, H, W, seed=2, sky_distance=70.0)
    sky_z = float(s.cam_to_world[5 // 2, 2, 3]) + 70.0
    fx, cx = float(s.K[0, 0]), float(s.K[0, 2])
    u = W // 2
    for t in range(5):
        yaw = math.atan2(float(s.cam_to_world[t, 0, 2]), float(s.cam_to_world[t, 0, 0]))
        d_z = math.cos(yaw) - math.sin(yaw) * (u - cx) / fx  # world z of the ray K^-1 [u, v, 1]
        expected = (sky_z - float(s.cam_to_world[t, 2, 3])) / d_z
        assert float(s.depth[t, 0, 0, u]) == pytest.approx(expected, rel=1e-5)


def test_lead_car_rear_face_depth():
    """Without weave the camera looks straight along z: the rear face of the lead car's body (which holds the
    car's centre: ground clearance < half the height < the belt line) is at z = centre - length/2."""
    s = render_sequence(3, H, W, seed=4, weave=0.0, parked_cars=0, moving_cars=1)
    assert s.moving == {1: True}
    for t in range(3):
        centre = s.object_poses[t, 0, :3, 3]
        face_z = float(centre[2] - s.object_sizes[0, 2] / 2 - s.cam_to_world[t, 2, 3])
        # the pixel looking at the middle of the face
        X = centre - s.cam_to_world[t, :3, 3]
        u = round(float(s.K[0, 0] * X[0] / face_z + s.K[0, 2]))
        v = round(float(s.K[1, 1] * X[1] / face_z + s.K[1, 2]))
        assert int(s.instance_masks[t, 0, v, u]) == 1
        assert float(s.depth[t, 0, v, u]) == pytest.approx(face_z, rel=1e-5)


def test_flow_is_projection_of_moved_point():
    """flow = project(T_{t->t+1} X_t + residual) - p, with X_t = depth K^-1 p; invalid where the point
    is behind camera t+1 (in this sequence an oncoming car passes the camera)."""
    s = render_sequence(20, H, W, seed=6)
    K = s.K.double()
    u, v = pixel_grid(H, W)
    pix = torch.stack([u, v, torch.ones_like(u)]).reshape(3, -1)
    for t in range(19):
        T = torch.linalg.inv(s.cam_to_world[t + 1].double()) @ s.cam_to_world[t].double()
        X = torch.linalg.inv(K) @ pix * s.depth[t, 0].double().reshape(1, -1)
        X_next = T[:3, :3] @ X + T[:3, 3:] + s.residual[t].double().reshape(3, -1)
        p = K @ X_next
        flow = (p[:2] / p[2:] - pix[:2]).reshape(2, H, W)
        valid = (X_next[2] > 0.05).reshape(1, H, W)
        assert torch.equal(s.flow_valid[t], valid)
        assert torch.allclose(s.flow[t].double() * valid, flow * valid, atol=2e-2)
        assert (s.flow[t][:, ~valid[0]] == 0).all()
    assert (~s.flow_valid).sum() > 0 and s.moving_masks[:-1][~s.flow_valid].all()


def test_residual_is_zero_on_static_points(seq):
    static = ~seq.moving_masks[:-1].expand(-1, 3, -1, -1)
    assert (seq.residual[static] == 0).all()
    assert (seq.residual.norm(dim=1) > 0.1).any()  # moving cars do move
    parked = [i for i, m in seq.moving.items() if not m]
    assert torch.allclose(seq.object_poses[0, [i - 1 for i in parked]], seq.object_poses[-1, [i - 1 for i in parked]])


def test_residual_of_a_straight_driving_car_is_its_translation():
    """A car driving straight (no yaw rate) translates: residual = R_{w->c,t+1} (c_{t+1} - c_t) on all its pixels."""
    s = render_sequence(3, H, W, seed=5, parked_cars=0, moving_cars=1)
    for t in range(2):
        mask = s.instance_masks[t, 0] == 1
        assert mask.sum() > 20
        step = s.object_poses[t + 1, 0, :3, 3] - s.object_poses[t, 0, :3, 3]
        expected = s.cam_to_world[t + 1, :3, :3].T @ step
        got = s.residual[t][:, mask]
        assert torch.allclose(got, expected[:, None].expand_as(got), atol=1e-4)


def test_residual_of_every_moving_car_is_its_rigid_motion():
    """On every pixel of a moving car (body, cabin and wheels alike) the residual is R_{w->c,t+1} (M X - X), X the
    pixel's world point (from depth and camera pose), M = pose_{t+1} pose_t^-1 the car's step; the turning car
    rotates, so this is more than a translation."""
    s = render_sequence(6, 64, 208, seed=1)
    u, v = pixel_grid(64, 208)
    rays = torch.linalg.inv(s.K.double()) @ torch.stack([u, v, torch.ones_like(u)]).reshape(3, -1)
    turning = 0
    for t in range(5):
        cam = s.cam_to_world[t].double()
        X = cam[:3, :3] @ (rays * s.depth[t, 0].double().reshape(1, -1)) + cam[:3, 3:]
        for i in (i for i, moving in s.moving.items() if moving):
            mask = (s.instance_masks[t, 0] == i).reshape(-1)
            step = s.object_poses[t + 1, i - 1].double() @ torch.linalg.inv(s.object_poses[t, i - 1].double())
            moved = step[:3, :3] @ X[:, mask] + step[:3, 3:]
            expected = s.cam_to_world[t + 1, :3, :3].double().T @ (moved - X[:, mask])
            assert torch.allclose(s.residual[t].double().reshape(3, -1)[:, mask], expected, atol=1e-3)
            turning += int(mask.sum()) if abs(float(step[0, 2])) > 1e-3 else 0
    assert turning > 100


def _world_point(s, t: int, car: int, x: float, y: float, z: float) -> torch.Tensor:
    """The world point [3] at (x, y, z) in the frame of car id `car` at frame t."""
    return (s.object_poses[t, car - 1].double() @ torch.tensor([x, y, z, 1.0], dtype=torch.float64))[:3]


def _pixel_of(s, t: int, X: torch.Tensor) -> tuple[int, int]:
    """(v, u) of the pixel centre nearest to the projection of world point X [3] in frame t."""
    cam = s.cam_to_world[t].double()
    p = s.K.double() @ (cam[:3, :3].T @ (X - cam[:3, 3]))
    return round(float(p[1] / p[2])), round(float(p[0] / p[2]))


@pytest.fixture(scope="module")
def lead():
    """The lead car alone, straight ahead (no weave): the camera sees it square from behind."""
    return render_sequence(2, 128, 416, seed=4, weave=0.0, parked_cars=0, moving_cars=1)


def test_road_shows_under_the_car_between_the_wheels(lead):
    """Ground clearance (0.30-0.38 m): a ray through the rear of the car 0.12 m above the road, midway between
    the wheels, passes under the body and meets the road at depth h fy / (v - cy); one 0.5 m up meets the
    body's rear face at z = centre - length/2."""
    s, h = lead, 1.65
    fy, cy = float(s.K[1, 1]), float(s.K[1, 2])
    _, height, length = s.object_sizes[0].tolist()
    for t in range(2):
        v, u = _pixel_of(s, t, _world_point(s, t, 1, 0.0, height / 2 - 0.12, -length / 2))
        assert int(s.instance_masks[t, 0, v, u]) == 0
        assert float(s.depth[t, 0, v, u]) == pytest.approx(h * fy / (v - cy), rel=1e-5)
        v, u = _pixel_of(s, t, _world_point(s, t, 1, 0.0, height / 2 - 0.5, -length / 2))
        face_z = float(s.object_poses[t, 0, 2, 3] - length / 2 - s.cam_to_world[t, 2, 3])
        assert int(s.instance_masks[t, 0, v, u]) == 1
        assert float(s.depth[t, 0, v, u]) == pytest.approx(face_z, rel=1e-5)


def test_ray_over_the_boot_beside_the_cabin_sees_past_the_car(lead):
    """The cabin is narrower than the body (by 0.2 m or more each side at the roof): a ray through the car's
    rear plane 0.1 m below the roof and 0.1 m inside its side passes over the boot beside the cabin and sees
    what is behind the car; at the car's middle the same height meets the rear window, set back from the
    rear face."""
    s = lead
    width, height, length = s.object_sizes[0].tolist()
    for t in range(2):
        front_z = float(s.object_poses[t, 0, 2, 3] + length / 2 - s.cam_to_world[t, 2, 3])
        for x in (width / 2 - 0.1, -width / 2 + 0.1):
            v, u = _pixel_of(s, t, _world_point(s, t, 1, x, -height / 2 + 0.1, -length / 2))
            assert int(s.instance_masks[t, 0, v, u]) == 0 and float(s.depth[t, 0, v, u]) > front_z
        v, u = _pixel_of(s, t, _world_point(s, t, 1, 0.0, -height / 2 + 0.1, -length / 2))
        assert int(s.instance_masks[t, 0, v, u]) == 1
        assert float(s.depth[t, 0, v, u]) > front_z - length + 0.5


def test_cabin_side_depth_is_its_sloped_plane():
    """A car parked on the right shows the camera its left side: the ray through the point of its cabin's left
    face (the cabin slab n.x <= d with n most along -x, tilted up: the side leans in) 0.15 m below the roof at
    the car's middle meets that plane at t = (d - n.o) / (n.dir) (car frame; t is the depth, dir having z = 1)."""
    s = render_sequence(1, 128, 416, seed=2, weave=0.0, moving_cars=0)
    cam = s.cam_to_world[0].double()
    ahead = s.object_poses[0, :, 2, 3] - cam[2, 3]
    car = next(i for i in range(1, len(s.moving) + 1) if s.object_poses[0, i - 1, 0, 3] > 0 and 6 < ahead[i - 1] < 20)
    slabs = s.object_parts[car - 1, 1].double()
    n, d = next((row[:3], row[4]) for row in slabs if row[3] == -math.inf and row[0] < -0.5)
    assert n[1] < 0 and n[2] == 0  # the side leans in towards the roof
    y = -float(s.object_sizes[car - 1, 1]) / 2 + 0.15
    X = _world_point(s, 0, car, float((d - n[1] * y) / n[0]), y, 0.0)
    v, u = _pixel_of(s, 0, X)
    to_car = torch.linalg.inv(s.object_poses[0, car - 1].double()) @ cam
    o = to_car[:3, 3]
    direction = to_car[:3, :3] @ torch.linalg.inv(s.K.double()) @ torch.tensor([u, v, 1.0], dtype=torch.float64)
    assert int(s.instance_masks[0, 0, v, u]) == car
    assert float(s.depth[0, 0, v, u]) == pytest.approx(float((d - n @ o) / (n @ direction)), rel=1e-5)


# (pixels, their right / left / lower / upper neighbours) as index pairs into [H,W] maps
_NEIGHBOURS = [
    (np.s_[:, :-1], np.s_[:, 1:]),
    (np.s_[:, 1:], np.s_[:, :-1]),
    (np.s_[:-1], np.s_[1:]),
    (np.s_[1:], np.s_[:-1]),
]


def test_moving_cars_partly_hide_each_other():
    """In every sequence some moving car is partly hidden by another one (the oncoming car in front of the turning
    car beyond it, either of them behind the lead car): its pixels border another moving car's, 0.5 m nearer."""
    for seed in range(4):
        s = render_sequence(10, 64, 208, seed=seed)
        moving = torch.tensor([False] + list(s.moving.values()))
        hidden = 0
        for ids, depth in zip(s.instance_masks[:, 0], s.depth[:, 0]):
            for a, b in _NEIGHBOURS:
                nearer = (ids[b] != ids[a]) & moving[ids[b]] & (depth[b] < depth[a] - 0.5)
                hidden += int((moving[ids[a]] & nearer).sum())
        assert hidden > 0, seed


def _footprints_overlap(corners: torch.Tensor) -> torch.Tensor:
    """Which pairs of rectangles on the road, given by their corners [M,4,2] (x, z) in order, overlap: bool [M,M]
    (separating axis test: they are apart iff their projections on some edge normal of either are disjoint)."""
    edges = corners.roll(-1, 1) - corners
    normals = torch.stack([-edges[..., 1], edges[..., 0]], -1)  # [M,4,2]
    M = len(corners)
    axes = torch.cat([normals[:, None].expand(-1, M, -1, -1), normals[None].expand(M, -1, -1, -1)], 2)  # [M,M,8,2]
    proj_a = torch.einsum("ikd,ijad->ijka", corners, axes)  # [M,M,4 corners,8 axes]
    proj_b = torch.einsum("jkd,ijad->ijka", corners, axes)
    apart = (proj_a.amax(2) < proj_b.amin(2)) | (proj_b.amax(2) < proj_a.amin(2))
    return ~apart.any(-1)


def test_cars_never_overlap():
    """No two cars' footprints (width x length at their poses) overlap in any frame: moving cars do not drive
    through each other, parked cars keep off the moving cars' paths and off each other."""
    signs = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]], dtype=torch.float64)
    square = torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]], dtype=torch.float64)
    assert _footprints_overlap(torch.stack([square, square + 1.5, square + 2.5]))[0].tolist() == [True, True, False]
    for seed in range(5):
        s = render_sequence(20, 8, 26, seed=seed)
        half = s.object_sizes[:, [0, 2]].double() / 2  # [M,2] (x, z)
        for t in range(20):
            pose = s.object_poses[t][:, [0, 2]][..., [0, 2, 3]].double()  # [M,2,3]: rotation and centre in (x, z)
            corners = (signs * half[:, None]) @ pose[..., :2].transpose(1, 2) + pose[:, None, :, 2]  # [M,4,2]
            overlap = _footprints_overlap(corners) & ~torch.eye(len(half), dtype=torch.bool)
            assert not overlap.any(), (seed, t, torch.nonzero(overlap) + 1)


def test_box_alone_iou_of_a_hand_made_mask():
    """IoU of "every pixel of the box" against the car's mask: visible / box area for a tight box; a wider
    (fractional, half-open) box counts every pixel centre inside it, other cars' pixels included."""
    instance = torch.tensor(
        [
            [0, 0, 0, 0, 0, 0, 0, 0],
            [0, 1, 1, 1, 0, 0, 0, 0],
            [0, 1, 1, 1, 1, 1, 0, 0],
            [0, 0, 1, 0, 0, 1, 0, 0],
            [0, 0, 0, 0, 2, 2, 2, 0],
            [0, 0, 0, 0, 2, 2, 2, 0],
        ]
    )
    boxes = torch.tensor([[1.0, 1.0, 6.0, 4.0], [4.0, 4.0, 7.0, 6.0], [0.5, 0.5, 6.5, 4.5], [0.0, 0.0, 2.0, 2.0]])
    ids = torch.tensor([1, 2, 1, 3])
    iou = box_alone_iou(instance, boxes, ids)
    assert torch.allclose(iou, torch.tensor([10 / 15, 1.0, 10 / 24, 0.0]))


def test_moving_cars_fill_their_boxes_far_less_than_boxes():
    """Box alone against the moving cars' masks (seed 0): tight boxes < 0.85, the paper's 10 % random margin
    lowers it further; without a margin `margin` equals `tight`."""
    s = render_sequence(10, 64, 208, seed=0)
    fill = box_fill(s)
    print(fill)
    assert fill["boxes"] > 20
    assert fill["tight"] < 0.85 and fill["margin"] < fill["tight"] - 0.05
    assert box_fill(s, max_margin=0.0)["margin"] == pytest.approx(fill["tight"])


def test_deterministic_by_seed():
    a = render_sequence(2, 24, 80, seed=11)
    b = render_sequence(2, 24, 80, seed=11)
    c = render_sequence(2, 24, 80, seed=12)
    for name in ("images", "depth", "instance_masks", "flow", "residual", "cam_to_world"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not torch.equal(a.images, c.images)


def test_boxes_are_tight_around_masks(seq):
    """Box = [min u, min v, max u + 1, max v + 1] of the mask; tiny or sliver-thin cars get none."""
    skipped = 0
    for t in range(4):
        mask = seq.instance_masks[t, 0].numpy()
        expected = {}
        for i in np.unique(mask[mask > 0]):
            v, u = np.nonzero(mask == i)
            box = [u.min(), v.min(), u.max() + 1, v.max() + 1]
            if len(u) >= 20 and box[2] - box[0] >= 4 and box[3] - box[1] >= 4:  # min_box_pixels, min_box_size
                expected[int(i)] = box
            else:
                skipped += 1
        got = {int(i): b.tolist() for i, b in zip(seq.box_ids[t], seq.boxes[t])}
        assert got == expected
    assert skipped > 0  # this sequence has cars too small for a box


def test_moving_masks_follow_instances(seq):
    moving_ids = torch.tensor([i for i, m in seq.moving.items() if m])
    assert torch.equal(seq.moving_masks, torch.isin(seq.instance_masks, moving_ids))


def test_moving_car_visible_in_most_frames():
    s = render_sequence(10, H, W, seed=7)
    frames_with_moving = (s.moving_masks.flatten(1).sum(1) > 20).float().mean()
    assert frames_with_moving >= 0.8


def _warp_errors(s, t: int, residual: bool) -> tuple[float, float, int]:
    """Mean |warped - target| over static and moving pixels that are in the source and not occluded."""
    T = invert_pose(s.cam_to_world[t + 1 : t + 2]) @ s.cam_to_world[t : t + 1]
    w = inverse_warp(
        s.images[t + 1 : t + 2],
        s.depth[t : t + 1],
        T,
        s.K[None],
        residual=s.residual[t : t + 1] if residual else None,
        src_depth=s.depth[t + 1 : t + 2],
    )
    visible = w.valid & ((w.projected_depth - w.computed_depth).abs() < 0.03 * w.computed_depth)
    err = (w.image - s.images[t : t + 1]).abs().mean(1, keepdim=True)
    moving = s.moving_masks[t : t + 1]
    return float(err[visible & ~moving].mean()), float(err[moving & w.valid].mean()), int((visible & moving).sum())


def test_inverse_warp_reproduces_static_world(big):
    """Brightness constancy: the rigid warp of frame t+1 with the true depth and pose reproduces frame t."""
    for t in range(3):
        static, moving, _ = _warp_errors(big, t, residual=False)
        print(f"frame {t}: rigid warp error static {static:.4f}, moving {moving:.4f}")
        assert static < 0.015
        assert moving > 3 * static  # the moving cars are misaligned by the rigid warp alone


def test_inverse_warp_with_residual_reproduces_moving_cars(big):
    for t in range(3):
        static, moving, n_moving = _warp_errors(big, t, residual=True)
        print(f"frame {t}: warp + residual error static {static:.4f}, moving {moving:.4f} ({n_moving} px)")
        assert n_moving > 500
        assert static < 0.015 and moving < 0.03


def test_texture_makes_pose_observable(big):
    """Photometric self-supervision needs texture: a pose 0.3 m off gives a clearly larger error."""
    t = 1
    T = invert_pose(big.cam_to_world[t + 1 : t + 2]) @ big.cam_to_world[t : t + 1]
    static = ~big.moving_masks[t : t + 1]
    errors = []
    for dx in (0.0, 0.3):
        T_off = T.clone()
        T_off[0, 0, 3] += dx
        w = inverse_warp(big.images[t + 1 : t + 2], big.depth[t : t + 1], T_off, big.K[None])
        errors.append(float((w.image - big.images[t : t + 1]).abs().mean(1, keepdim=True)[w.valid & static].mean()))
    assert errors[1] > 2.5 * errors[0], errors


def test_bad_arguments_raise():
    with pytest.raises(TypeError, match="unknown synthetic-world option"):
        render_sequence(2, H, W, seed=0, parked=3)
    with pytest.raises(ValueError, match="num_frames"):
        render_sequence(0, H, W)
    with pytest.raises(ValueError, match="parked_cars"):
        render_sequence(2, H, W, parked_cars=-1)
    with pytest.raises(ValueError, match="car_speed"):
        render_sequence(2, H, W, car_speed=(1.0, 0.5))


@pytest.mark.parametrize("gt_dtype", ["float32", "float16"])
def test_write_dataset_round_trips_through_format(tmp_path, gt_dtype):
    names = write_dataset(tmp_path, 2, 3, 24, 80, seed=5, gt_dtype=gt_dtype, progress=False)
    assert fmt.read_split(tmp_path, "train") == names[:1] and fmt.read_split(tmp_path, "val") == names[1:]
    s = render_sequence(3, 24, 80, seed=sequence_seed(5, 1))
    seq_dir = tmp_path / names[1]
    assert fmt.list_frames(seq_dir) == [0, 1, 2]
    assert np.allclose(fmt.read_intrinsics(seq_dir), s.K.numpy())
    assert np.allclose(fmt.read_poses(seq_dir), s.cam_to_world.double().numpy(), atol=1e-6)
    tol = 1e-6 if gt_dtype == "float32" else 1e-3
    for t in range(3):
        png = fmt.read_image(seq_dir / f"{fmt.frame_name(t)}.png")
        assert np.abs(png - s.images[t].permute(1, 2, 0).numpy()).max() <= 0.5 / 255 + 1e-6
        assert np.allclose(fmt.read_boxes(seq_dir, t), s.boxes[t].numpy())
        gt = fmt.read_gt(seq_dir, t)
        assert gt["depth"].dtype == np.dtype(gt_dtype)
        assert np.allclose(gt["depth"], s.depth[t, 0].numpy(), rtol=tol)
        assert np.array_equal(gt["instance"], s.instance_masks[t, 0].numpy())
        assert np.array_equal(gt["moving"], s.moving_masks[t, 0].numpy())
        if t < 2:
            assert np.allclose(gt["flow"], s.flow[t].numpy(), rtol=tol, atol=tol * 10)
            assert np.allclose(gt["residual"], s.residual[t].numpy(), rtol=tol, atol=tol)
            assert np.array_equal(gt["flow_valid"], s.flow_valid[t, 0].numpy())
        else:
            assert "flow" not in gt and "residual" not in gt


def test_write_splits_lists_each_split_and_renders_once(tmp_path):
    """Two seeds as train / val (their own streets, listed after both rendered); the same triple twice shares them."""
    write_splits(tmp_path / "a", {"train": (2, 2, 1), "val": (1, 2, 7)}, 24, 80)
    assert fmt.read_split(tmp_path / "a", "train") == ["synth_0001_000", "synth_0001_001"]
    assert fmt.read_split(tmp_path / "a", "val") == ["synth_0007_000"]
    frame = tmp_path / "a" / "synth_0007_000" / "000000.png"
    stamp = frame.stat().st_mtime_ns
    write_splits(tmp_path / "a", {"train": (2, 2, 1), "val": (1, 2, 7)}, 24, 80)  # every split file there: no rendering
    assert frame.stat().st_mtime_ns == stamp
    # a folder whose train.txt lists other streets (as an earlier train_reference.sh left one): refused, named
    fmt.write_split(tmp_path / "a", "train", ["synth_0007_000"])
    with pytest.raises(ValueError, match=r"train\.txt lists 1 sequences \(synth_0007_000, \.\.\.\), not the 2 streets of seed 1"):
        write_splits(tmp_path / "a", {"train": (2, 2, 1), "val": (1, 2, 7)}, 24, 80)
    write_splits(tmp_path / "b", {"train": (1, 2, 3), "val": (1, 2, 3)}, 24, 80)
    assert fmt.read_split(tmp_path / "b", "train") == fmt.read_split(tmp_path / "b", "val") == ["synth_0003_000"]
    assert sorted(p.name for p in (tmp_path / "b").iterdir() if p.is_dir()) == ["synth_0003_000"]


def test_cli_synth_writes_a_dataset(tmp_path, capsys):
    args = ["--sequences", "1", "--frames", "2", "--height", "24", "--width", "80", "--no-progress"]
    rc = cli.main(["synth", "--out", str(tmp_path), *args])
    assert rc == 0
    seq_dir = tmp_path / fmt.read_split(tmp_path, "train")[0]
    assert fmt.list_frames(seq_dir) == [0, 1] and "wrote 1 sequences" in capsys.readouterr().out


def test_cli_synth_never_clobbers(tmp_path, capsys):
    """Finding 2 of issue 18: `synth` into a non-empty folder used to rewrite its train.txt."""
    args = ["--sequences", "2", "--frames", "2", "--height", "24", "--width", "80", "--no-progress"]
    (tmp_path / "train.txt").write_text("my_sequence\n")
    assert cli.main(["synth", "--out", str(tmp_path), *args]) == 2
    assert "not empty" in capsys.readouterr().err and sorted(p.name for p in tmp_path.iterdir()) == ["train.txt"]
    assert fmt.read_split(tmp_path, "train") == ["my_sequence"]
    assert cli.main(["synth", "--out", str(tmp_path), *args, "--overwrite"]) == 0
    assert fmt.read_split(tmp_path, "train") == ["synth_0000_000"] and fmt.read_split(tmp_path, "val") == ["synth_0000_001"]


SAMPLES = Path(__file__).resolve().parents[1] / "data_samples" / "synthetic"


def test_data_samples_are_what_the_generator_writes():
    """data_samples/synthetic is `dacsac-lite synth ... --seed 0 --gt-dtype float16` (its README's command)."""
    names = fmt.read_split(SAMPLES, "train") + fmt.read_split(SAMPLES, "val")
    assert names == ["synth_0000_000", "synth_0000_001", "synth_0000_002"]
    seq_dir = SAMPLES / names[2]
    s = render_sequence(10, 128, 416, seed=sequence_seed(0, 2))
    assert fmt.list_frames(seq_dir) == list(range(10))
    assert np.allclose(fmt.read_intrinsics(seq_dir), s.K.numpy())
    for t in (0, 9):
        png = fmt.read_image(seq_dir / f"{fmt.frame_name(t)}.png")
        assert np.abs(png - s.images[t].permute(1, 2, 0).numpy()).max() <= 1.0 / 255 + 1e-6
        gt = fmt.read_gt(seq_dir, t)
        assert gt["depth"].dtype == np.float16
        assert np.allclose(gt["depth"].astype(np.float32), s.depth[t, 0].numpy(), rtol=1e-3)
        assert np.array_equal(gt["instance"], s.instance_masks[t, 0].numpy())
    samples = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert samples <= 10 * 2**20  # the synthetic sample frames stay small
    for checkpoint in (SAMPLES.parent / "checkpoints").glob("*.pt"):  # and so does every shipped checkpoint
        assert checkpoint.stat().st_size <= 10 * 2**20, checkpoint.name
