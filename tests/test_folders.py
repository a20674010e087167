"""Tests of dacsac_lite.data.folders on tiny prepared datasets written with the format helpers.

The scene is a textured plane `Z = 6` (world) seen by a moving, slightly rotating camera, rendered
analytically here, so depth, poses and flow are exact ground truth independent of the dataset code.
"""

import math

import numpy as np
import pytest
import torch

from dacsac_lite.data import format as fmt
from dacsac_lite.data.folders import (
    SequenceFolder,
    collate_snippets,
    flip_item,
    jitter_images,
    resize_batch,
    resize_item,
    scale_crop_item,
)
from dacsac_lite.geometry import backproject, inverse_warp, invert_pose, pose_vec2mat, project

H, W = 24, 40
PLANE_Z = 6.0


def _K(h=H, w=W):
    # an off-centre principal point, so that a wrong flip of cx shows
    return np.array([[30.0, 0.0, (w - 1) / 2 - 1.3], [0.0, 28.0, (h - 1) / 2 + 0.7], [0.0, 0.0, 1.0]])


def _pose(t: int) -> np.ndarray:
    """Camera-to-world of frame t: moving forward and right, yawing and pitching slightly."""
    vec = torch.tensor([[0.15 * t, 0.03 * t, 0.25 * t, 0.01 * t, -0.015 * t, 0.005 * t]], dtype=torch.float64)
    return pose_vec2mat(vec)[0].numpy()


def _texture(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    return np.stack(
        [0.5 + 0.3 * np.sin(1.7 * X) * np.cos(1.1 * Y), 0.5 + 0.3 * np.cos(2.3 * Y + 0.5 * X), 0.4 + 0.2 * np.sin(0.9 * X + 1.3 * Y)],
        axis=-1,
    )


def _render(t: int, K: np.ndarray, h: int, w: int):
    """Exact image [h,w,3], depth [h,w] and world points [h,w,3] of the plane seen from frame t."""
    P = _pose(t)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.linalg.solve(K, np.stack([u, v, np.ones_like(u)]).reshape(3, -1))  # camera rays with z = 1
    d = P[:3, :3] @ rays
    depth = (PLANE_Z - P[2, 3]) / d[2]  # camera z of the hit point, since the ray has z = 1
    Xw = P[:3, 3:] + d * depth
    return _texture(Xw[0], Xw[1]).reshape(h, w, 3), depth.reshape(h, w), Xw.T.reshape(h, w, 3)


def _write_sequence(seq_dir, num_frames=5, h=H, w=W, frames=None):
    K = _K(h, w)
    fmt.write_intrinsics(seq_dir, K)
    frames = list(range(num_frames)) if frames is None else frames
    fmt.write_poses(seq_dir, np.stack([_pose(t) for t in range(max(frames) + 1)]))
    for t in frames:
        image, depth, Xw = _render(t, K, h, w)
        fmt.write_image(seq_dir / f"{fmt.frame_name(t)}.png", image)
        instance = np.zeros((h, w), np.int32)
        instance[5:12, 8 + t : 20 + t] = 3
        gt = {"depth": depth.astype(np.float32), "instance": instance, "moving": instance > 0}
        if t + 1 in frames:
            Pn = _pose(t + 1)
            Xn = (np.linalg.inv(Pn) @ np.concatenate([Xw.reshape(-1, 3).T, np.ones((1, h * w))]))[:3]
            uvn = (K @ (Xn / Xn[2]))[:2].reshape(2, h, w)
            v, u = np.mgrid[0:h, 0:w]
            gt["flow"] = (uvn - np.stack([u, v])).astype(np.float32)
            gt["residual"] = np.zeros((3, h, w), np.float32)  # the plane is static
        fmt.write_gt(seq_dir, t, **gt)
        fmt.write_boxes(seq_dir, t, np.array([[8 + t, 5, 20 + t, 12]]))
    return K


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("prepared")
    for name in ("seq_a", "seq_b", "seq_c"):
        _write_sequence(root / name)
    fmt.write_split(root, "train", ["seq_a", "seq_b"])
    fmt.write_split(root, "val", ["seq_c"])
    return root


def _warp(item, s=0):
    """Inverse-warp frame s+1 into frame s with the item's gt depth, pose and residual."""
    T = invert_pose(item["gt_pose"][s + 1 : s + 2].double()) @ item["gt_pose"][s : s + 1].double()
    return inverse_warp(
        item["images"][s + 1 : s + 2], item["gt_depth"][s : s + 1], T.float(), item["K"][None],
        residual=item["gt_residual"][s : s + 1],
    )


def _static_error(item, s=0):
    """Mean |I_s - warp(I_{s+1})| over valid pixels (gt depth, pose, residual), and the number of valid pixels."""
    out = _warp(item, s)
    valid = out.valid.expand_as(out.image)
    return (out.image - item["images"][s : s + 1]).abs()[valid].mean().item(), int(out.valid.sum())


def _flow_from_geometry(item, s=0):
    """Flow s -> s+1 implied by the item's gt depth, pose and K: inverse-warp pixel positions minus the grid."""
    T = invert_pose(item["gt_pose"][s + 1 : s + 2].double()) @ item["gt_pose"][s : s + 1].double()
    pts = backproject(item["gt_depth"][s : s + 1].double(), item["K"][None].double())
    pts = (T[:, :3, :3] @ pts.reshape(1, 3, -1) + T[:, :3, 3:]).reshape(pts.shape)
    uv, _ = project(pts, item["K"][None].double())
    h, w = uv.shape[-2:]
    v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return uv[0] - torch.stack([u, v]).double()


# ----------------------------------------------------------------------------------------------
# Indexing and loading
# ----------------------------------------------------------------------------------------------


def test_snippets_per_split_and_target_is_middle(root):
    train = SequenceFolder(root, split="train")
    assert len(train) == 2 * 3  # 5 frames -> 3 windows of 3, two sequences
    assert len(SequenceFolder(root, split="val")) == 3
    assert len(SequenceFolder(root, split=None)) == 9
    assert len(SequenceFolder(root, split="train", sequence_length=5)) == 2
    item = train[1]
    assert item["sequence"] == "seq_a" and item["frame"] == 2  # window (1, 2, 3), target in the middle
    exp_image, exp_depth, _ = _render(2, _K(), H, W)
    assert torch.allclose(item["images"][1].permute(1, 2, 0), torch.from_numpy(exp_image).float(), atol=0.5 / 255 + 1e-6)
    assert torch.allclose(item["gt_depth"][1, 0], torch.from_numpy(exp_depth).float(), rtol=1e-6)
    assert torch.allclose(item["gt_pose"][0], torch.from_numpy(_pose(1)).float(), atol=1e-6)
    assert torch.allclose(item["K"], torch.from_numpy(_K()).float())
    assert torch.equal(item["boxes"][2], torch.tensor([[11.0, 5.0, 23.0, 12.0]]))  # frame 3's box


def test_item_shapes_and_dtypes(root):
    item = SequenceFolder(root, split="train", sequence_length=3)[0]
    assert item["images"].shape == (3, 3, H, W) and item["images"].dtype == torch.float32
    assert item["K"].shape == (3, 3)
    assert len(item["boxes"]) == 3 and all(b.shape == (1, 4) for b in item["boxes"])
    assert item["gt_depth"].shape == (3, 1, H, W) and item["gt_depth"].dtype == torch.float32
    assert item["gt_instance"].shape == (3, 1, H, W) and item["gt_instance"].dtype == torch.int64
    assert item["gt_moving"].shape == (3, 1, H, W) and item["gt_moving"].dtype == torch.bool
    assert item["gt_residual"].shape == (2, 3, H, W) and item["gt_flow"].shape == (2, 2, H, W)
    assert item["gt_pose"].shape == (3, 4, 4)


def test_stored_flow_is_the_geometric_flow(root):
    # ties the hand-rendered ground truth to the library's camera model: the basis of the augmentation tests
    item = SequenceFolder(root, split="train")[0]
    assert (item["gt_flow"][0].double() - _flow_from_geometry(item)).abs().max() < 1e-3
    err, n = _static_error(item)
    assert err < 0.02 and n > 0.8 * H * W


def test_windows_skip_gaps_and_missing_gt(tmp_path):
    _write_sequence(tmp_path / "gappy", frames=[0, 1, 2, 4, 5, 6, 7])
    ds = SequenceFolder(tmp_path, split=None)
    assert [w for _, w in ds.samples] == [[0, 1, 2], [4, 5, 6], [5, 6, 7]]
    # frame 2 has no flow (frame 3 missing), but it is the last frame of its window, so flow is still there
    assert "gt_flow" in ds[0]


def test_sequence_without_ground_truth_has_only_images_k_boxes(tmp_path):
    seq = tmp_path / "plain"
    fmt.write_intrinsics(seq, _K())
    for t in range(3):
        fmt.write_image(seq / f"{fmt.frame_name(t)}.png", np.zeros((H, W, 3), np.uint8))
    item = SequenceFolder(tmp_path, split=None)[0]
    assert set(item) == {"images", "K", "boxes", "sequence", "frame"}
    assert all(b.shape == (0, 4) for b in item["boxes"])


def test_clear_errors(tmp_path, root):
    with pytest.raises(FileNotFoundError, match="not found"):
        SequenceFolder(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="train.txt"):
        SequenceFolder(tmp_path, split="train")
    fmt.write_split(tmp_path, "train", ["ghost"])
    with pytest.raises(FileNotFoundError, match="ghost"):
        SequenceFolder(tmp_path, split="train")
    with pytest.raises(ValueError, match="sequence_length"):
        SequenceFolder(root, sequence_length=1)
    with pytest.raises(ValueError, match="height and width"):
        SequenceFolder(root, height=16)
    with pytest.raises(ValueError, match="no snippet"):
        SequenceFolder(root, sequence_length=9)
    bad = tmp_path / "bad"
    _write_sequence(bad / "s", num_frames=3)
    fmt.write_gt(bad / "s", 1, depth=np.full((H, W), np.nan, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        SequenceFolder(bad, split=None)[0]


# ----------------------------------------------------------------------------------------------
# Augmentations keep the geometry consistent
# ----------------------------------------------------------------------------------------------


def test_flip_hand_values(root):
    item = SequenceFolder(root, split="train")[0]
    f = flip_item(item)
    assert f["K"][0, 2].item() == pytest.approx(W - 1 - item["K"][0, 2].item())
    assert torch.equal(f["K"][1], item["K"][1]) and f["K"][0, 0] == item["K"][0, 0]
    assert torch.equal(f["images"][..., 0], item["images"][..., W - 1])
    assert torch.equal(f["boxes"][0], torch.tensor([[W - 20.0, 5.0, W - 8.0, 12.0]]))
    assert torch.equal(f["gt_flow"][:, 0, :, 3], -item["gt_flow"][:, 0, :, W - 4])
    assert torch.equal(f["gt_flow"][:, 1, :, 3], item["gt_flow"][:, 1, :, W - 4])
    # relative motion: translation x and the rotations about y and z change sign
    T = invert_pose(item["gt_pose"][1:2]) @ item["gt_pose"][0:1]
    Tf = invert_pose(f["gt_pose"][1:2]) @ f["gt_pose"][0:1]
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
    assert torch.allclose(Tf[0], M @ T[0] @ M, atol=1e-5)
    assert Tf[0, 0, 3] == pytest.approx(-T[0, 0, 3].item(), abs=1e-6)


def test_flip_keeps_warp_aligned_and_flow_geometric(root):
    item = SequenceFolder(root, split="train")[0]
    f = flip_item(item)
    err, n = _static_error(item)
    err_f, n_f = _static_error(f)
    assert err_f == pytest.approx(err, rel=0.1, abs=1e-3) and n_f > 0.8 * H * W
    assert (f["gt_flow"][0].double() - _flow_from_geometry(f)).abs().max() < 1e-3
    # warping the flipped snippet is the flipped warp of the snippet (exact: a flip does not resample)
    out = _warp(item)
    out_f = _warp(f)
    assert torch.equal(out_f.valid, out.valid.flip(-1))
    assert (out_f.image - out.image.flip(-1)).abs().max() < 1e-4
    # flipping twice is the identity
    ff = flip_item(f)
    for key in ("images", "K", "gt_depth", "gt_flow", "gt_residual", "gt_pose"):
        assert torch.allclose(ff[key], item[key]), key


def test_scale_crop_hand_values(root):
    item = SequenceFolder(root, split="train")[0]
    sx, sy, x0, y0 = 1.1, 1.05, 3.0, 1.0
    out = scale_crop_item(item, sx, sy, x0, y0, H, W)
    K, K2 = item["K"], out["K"]
    assert K2[0, 0].item() == pytest.approx(sx * K[0, 0].item()) and K2[1, 1].item() == pytest.approx(sy * K[1, 1].item())
    assert K2[0, 2].item() == pytest.approx(sx * K[0, 2].item() - x0, abs=1e-5)
    assert K2[1, 2].item() == pytest.approx(sy * K[1, 2].item() - y0, abs=1e-5)
    # box [8, 5, 20, 12] -> [8.8 - 3, 5.25 - 1, 22 - 3, 12.6 - 1]
    assert torch.allclose(out["boxes"][0], torch.tensor([[5.8, 4.25, 19.0, 11.6]]), atol=1e-5)
    # output pixel (u', v') = (10, 7) shows input (13/1.1, 8/1.05) = (11.82, 7.62): nearest pixel (12, 8)
    assert out["gt_depth"][0, 0, 7, 10] == item["gt_depth"][0, 0, 8, 12]
    assert out["gt_flow"][0, 0, 7, 10].item() == pytest.approx(sx * item["gt_flow"][0, 0, 8, 12].item(), rel=1e-6)
    assert out["gt_flow"][0, 1, 7, 10].item() == pytest.approx(sy * item["gt_flow"][0, 1, 8, 12].item(), rel=1e-6)
    # ground truth: the output is what a camera with K' sees (rendered anew), up to bilinear / nearest resampling
    image, depth, _ = _render(0, K2.double().numpy(), H, W)
    assert (out["images"][0].permute(1, 2, 0) - torch.from_numpy(image).float()).abs().mean() < 0.01
    assert ((out["gt_depth"][0, 0] - torch.from_numpy(depth).float()).abs() / out["gt_depth"][0, 0]).median() < 0.01
    with pytest.raises(ValueError, match="leaves"):
        scale_crop_item(item, 1.0, 1.0, 2.0, 0.0, H, W)


def test_scale_crop_keeps_warp_aligned_and_flow_geometric(root):
    item = SequenceFolder(root, split="train")[0]
    err, _ = _static_error(item)
    out = scale_crop_item(item, 1.15, 1.12, 5.0, 2.0, H, W)
    err_s, n_s = _static_error(out)
    assert err_s < 1.5 * err + 2e-3 and n_s > 0.7 * H * W
    # nearest-sampled depth belongs to a ray up to half a pixel away: flow agrees to a few hundredths of a pixel
    assert (out["gt_flow"][0].double() - _flow_from_geometry(out)).abs().max() < 0.1
    # the boxes still cover the same instance pixels
    x1, y1, x2, y2 = out["boxes"][0][0].tolist()
    inside = out["gt_instance"][0, 0, math.ceil(y1) : math.ceil(y2), math.ceil(x1) : math.ceil(x2)]
    assert (inside == 3).float().mean() > 0.85 and (out["gt_instance"][0] == 3).sum() <= inside.numel() * 1.15


def test_resize_on_load_updates_k_and_keeps_alignment(root):
    ds = SequenceFolder(root, split="train", height=16, width=27)
    item = ds[0]
    assert item["images"].shape == (3, 3, 16, 27) and item["gt_depth"].shape == (3, 1, 16, 27)
    s = (27 - 1) / (W - 1)
    assert item["K"][0, 0].item() == pytest.approx(30.0 * s, rel=1e-6)
    assert item["K"][0, 2].item() == pytest.approx(((W - 1) / 2 - 1.3) * s, rel=1e-6)
    # depth of the resized grid is the exact depth of the rays of the new K at the outer pixel centres
    _, exact, _ = _render(0, item["K"].double().numpy(), 16, 27)
    assert item["gt_depth"][0, 0, 0, 0].item() == pytest.approx(exact[0, 0], rel=1e-5)
    assert item["gt_depth"][0, 0, -1, -1].item() == pytest.approx(exact[-1, -1], rel=1e-5)
    err, n = _static_error(item)
    assert err < 0.04 and n > 0.7 * 16 * 27


def test_jitter_changes_only_colours_and_identity_is_identity(root):
    item = SequenceFolder(root, split="train")[0]
    x = item["images"]
    assert torch.allclose(jitter_images(x, 1.0, 1.0, 1.0, 0.0), x, atol=1e-5)
    y = jitter_images(x, 1.2, 1.0, 1.0, 0.0)
    assert torch.allclose(y, (1.2 * x).clamp(0, 1), atol=1e-6)
    z = jitter_images(x, 1.0, 0.5, 1.0, 0.0)  # halfway to the snippet's mean grey, the same for every frame
    grey = (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).mean()
    assert torch.allclose(z, 0.5 * x + 0.5 * grey, atol=1e-6)
    assert jitter_images(x, 1.0, 1.0, 0.5, 0.3).shape == x.shape


def test_augmented_dataset_is_deterministic_and_consistent(root):
    a = SequenceFolder(root, split="train", augment=True, seed=3, box_margin=0.1)
    b = SequenceFolder(root, split="train", augment=True, seed=3, box_margin=0.1)
    c = SequenceFolder(root, split="train", augment=True, seed=4, box_margin=0.1)
    items_a = [a[i] for i in range(len(a))]
    for i, it in enumerate(items_a):
        jt = b[i]
        assert torch.equal(it["images"], jt["images"]) and torch.equal(it["K"], jt["K"])
        assert all(torch.equal(p, q) for p, q in zip(it["boxes"], jt["boxes"]))
    assert any(not torch.equal(it["K"], c[i]["K"]) for i, it in enumerate(items_a))
    a.set_epoch(1)
    assert any(not torch.equal(it["K"], a[i]["K"]) for i, it in enumerate(items_a))
    flipped = 0
    for it in items_a:
        flipped += int(it["K"][0, 2] > (W - 1) / 2)  # the stored cx is left of the centre
        assert it["images"].shape == (3, 3, H, W)
        assert (it["gt_flow"][0].double() - _flow_from_geometry(it)).abs().max() < 0.1
        for box in it["boxes"]:
            assert box.shape[0] == 1 and (box[:, :2] >= 0).all() and (box[:, 2] <= W).all() and (box[:, 3] <= H).all()
    assert 0 < flipped < len(items_a)  # both branches drawn


def test_box_margin_widens_boxes_up_to_the_fraction(root):
    plain = SequenceFolder(root, split="train")[0]["boxes"][0][0]
    wide = SequenceFolder(root, split="train", box_margin=0.1, seed=0)[0]["boxes"][0][0]
    w, h = (plain[2] - plain[0]).item(), (plain[3] - plain[1]).item()
    grow = torch.tensor([plain[0] - wide[0], plain[1] - wide[1], wide[2] - plain[2], wide[3] - plain[3]])
    limit = torch.tensor([w, h, w, h]) * 0.1
    assert (grow >= 0).all() and (grow <= limit + 1e-5).all() and (grow > 0).any()


def test_collate_snippets(root):
    ds = SequenceFolder(root, split="train")
    batch = collate_snippets([ds[0], ds[4]])
    assert batch["images"].shape == (2, 3, 3, H, W) and batch["K"].shape == (2, 3, 3)
    assert batch["gt_pose"].shape == (2, 3, 4, 4) and batch["gt_residual"].shape == (2, 2, 3, H, W)
    assert len(batch["boxes"]) == 2 and len(batch["boxes"][0]) == 3 and batch["boxes"][1][0].shape == (1, 4)
    assert batch["sequence"] == ["seq_a", "seq_b"] and batch["frame"].tolist() == [1, 2]
    with pytest.raises(ValueError, match="empty"):
        collate_snippets([])
    loader = torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate_snippets)
    assert next(iter(loader))["images"].shape == (3, 3, 3, H, W)


def test_resize_batch_resizes_every_snippet_with_its_k_and_boxes(root):
    ds = SequenceFolder(root, split="train")
    batch = resize_batch(collate_snippets([ds[0], ds[4]]), 16, 27)
    assert batch["images"].shape == (2, 3, 3, 16, 27) and batch["gt_depth"].shape == (2, 3, 1, 16, 27)
    sx, sy = (27 - 1) / (W - 1), (16 - 1) / (H - 1)  # the outer pixel centres kept
    assert batch["K"][:, 0, 0].tolist() == pytest.approx([30.0 * sx] * 2, rel=1e-6)
    assert batch["K"][:, 1, 1].tolist() == pytest.approx([28.0 * sy] * 2, rel=1e-6)
    for i, j in enumerate([0, 4]):
        assert torch.allclose(batch["boxes"][i][0], ds[j]["boxes"][0] * torch.tensor([sx, sy, sx, sy]), atol=1e-5)
    assert batch["sequence"] == ["seq_a", "seq_b"] and batch["frame"].tolist() == [1, 2]
    err, n = _static_error({k: v[1] for k, v in batch.items()})  # the second snippet still warps onto itself
    assert err < 0.04 and n > 0.7 * 16 * 27


def test_resize_item_is_a_no_op_at_the_same_size(root):
    item = SequenceFolder(root, split="train")[0]
    assert resize_item(item, H, W) is item


# ----------------------------------------------------------------------------------------------
# The same checks on the synthetic world (moving cars, occlusions, real boxes)
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    from dacsac_lite.data.synthetic import write_dataset

    root = tmp_path_factory.mktemp("synth")
    write_dataset(root, num_sequences=1, num_frames=3, height=48, width=160, seed=0, progress=False)
    return root


def _errors(item, s=0):
    """Mean photometric error of frame s vs warped frame s+1 on valid static and valid moving pixels."""
    out = _warp(item, s)
    e = (out.image - item["images"][s : s + 1]).abs().mean(1, keepdim=True)
    moving = item["gt_moving"][s : s + 1]
    return e[out.valid & ~moving].mean().item(), e[out.valid & moving].mean().item()


def _box_cover(item, s=0, grow=0):
    """Fraction of object pixels of frame s inside one of its boxes (each side moved out by `grow` pixels)."""
    obj = item["gt_instance"][s, 0] > 0
    inside = torch.zeros_like(obj)
    for x1, y1, x2, y2 in item["boxes"][s].tolist():
        rows = slice(max(math.ceil(y1) - grow, 0), math.ceil(y2) + grow)
        inside[rows, max(math.ceil(x1) - grow, 0) : math.ceil(x2) + grow] = True
    return (inside & obj).sum().item() / max(obj.sum().item(), 1)


@pytest.mark.parametrize("augmentation", ["flip", "scale_crop", "dataset"])
def test_augmentations_keep_synthetic_world_aligned(synth_root, augmentation):
    ds = SequenceFolder(synth_root, split=None)
    item = ds[0]
    static, moving = _errors(item)
    assert static < 0.04 and moving < 0.04  # gt depth, pose and residual align both
    cover = _box_cover(item)  # < 1: cars under `min_box_pixels` have no box
    assert cover > 0.95
    if augmentation == "flip":
        aug = flip_item(item)
    elif augmentation == "scale_crop":
        aug = scale_crop_item(item, 1.14, 1.1, 17.0, 3.0, 48, 160)
    else:  # the dataset's own draws, over several seeds (flip, scale-crop and jitter)
        aug = SequenceFolder(synth_root, split=None, augment=True, seed=5, jitter_prob=0.0)[0]
    static_a, moving_a = _errors(aug)
    assert static_a < 1.25 * static + 0.005, (static, static_a)
    assert moving_a < 1.25 * moving + 0.01, (moving, moving_a)
    # boxes follow their objects: up to the half-pixel ambiguity of nearest resampling of small objects
    assert _box_cover(aug, grow=1) > cover - 0.005 and _box_cover(aug) > 0.85
    if augmentation == "flip":
        assert _box_cover(aug) == cover
