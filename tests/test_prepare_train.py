"""From a real-dataset layout to training: `prepare` output that the trainer runs on, the generated stand-ins
of `dacsac_lite.data.fixtures` (their readers must give back the world's depth) and `dacsac_lite.fullrun`."""

import json

import numpy as np
import pytest
import torch
from test_kitti import DATE, write_kitti_raw

from dacsac_lite import fullrun
from dacsac_lite.data import cityscapes, fixtures, kitti
from dacsac_lite.data import format as fmt
from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.train.checkpoint import load_checkpoint
from dacsac_lite.train.config import load_config
from dacsac_lite.train.runlog import read_log
from dacsac_lite.train.trainer import Trainer


def _group(state: dict, prefix: str) -> dict:
    return {k: v for k, v in state.items() if k.startswith(prefix) and v.is_floating_point()}


def _same(a: dict, b: dict) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def test_prepared_kitti_fixture_trains_three_phases(tmp_path):
    raw = write_kitti_raw(tmp_path / "raw", frames=3, width=64, height=40)
    summary = kitti.prepare_kitti_raw(raw, tmp_path / "prep", width=64, height=40, progress=False)
    assert summary["frames"] == 3 and summary["train"] == 1
    cfg = load_config(overrides=[
        f"data.root={tmp_path / 'prep'}", "data.height=40", "data.width=64", "model.preset=lite",
        "train.epochs=[1, 1, 1]", "train.samples_per_epoch=1", "train.batch_size=1", "train.lr=1e-3",
        f"train.out_dir={tmp_path / 'run'}", "train.progress=false",
    ])  # fmt: skip
    trainer = Trainer(cfg)
    start = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
    trainer.fit()
    records = read_log(tmp_path / "run" / "log.jsonl")
    losses = [r["loss"] for r in records if r["kind"] == "train"]
    assert len(losses) == 3 and np.isfinite(losses).all() and not any(r["kind"] == "skip" for r in records)
    phase = {i: load_checkpoint(tmp_path / "run" / f"phase{i}.pt")["model"] for i in (1, 2, 3)}
    depth, res = "depth_net.", "motion_net.residual_decoder."
    # Table 1: phase 1 trains DepthNet, not the residual decoder; phase 2 the residual decoder, not DepthNet
    assert not _same(_group(start, depth), _group(phase[1], depth))
    assert _same(_group(start, res), _group(phase[1], res))
    assert _same(_group(phase[1], depth), _group(phase[2], depth))
    assert not _same(_group(phase[1], res), _group(phase[2], res))
    assert not _same(_group(phase[2], depth), _group(phase[3], depth))
    assert all(torch.isfinite(v).all() for v in trainer.model.state_dict().values() if v.is_floating_point())


def test_kitti_fixture_lidar_gives_back_the_world_depth(tmp_path):
    root = fixtures.write_kitti(tmp_path, frames=2, height=24, width=80, sceneflow_pairs=1, odometry_frames=0)
    world = render_sequence(2, 24, 80, seed=fixtures.KITTI_TRAIN_DRIVE)
    drive = kitti.Drive(root / "raw" / DATE / f"{DATE}_drive_{fixtures.KITTI_TRAIN_DRIVE:04d}_sync")
    gt = kitti.gt_depth_from_velodyne(drive.calib_dir, drive.velodyne_path(1))
    z = world.depth[1, 0].numpy()
    expected = np.zeros_like(z)
    expected[::2] = np.where(z[::2] < fixtures.LIDAR_RANGE, z[::2], 0.0)  # every 2nd row, sky out of range
    np.testing.assert_allclose(gt, expected, rtol=1e-5)
    assert kitti.read_eigen_test_files(root / "splits" / "eigen_test_files.txt")[1][1:] == (1, 2)
    sample = kitti.read_sceneflow_sample(root / "scene_flow", 0, root / "scene_flow_calib")
    pair = render_sequence(2, 24, 80, seed=100)
    valid = sample.gt.disp0_valid
    focal = float(pair.K[0, 0])
    np.testing.assert_allclose(sample.gt.disp0[valid], focal * 0.54 / pair.depth[0, 0].numpy()[valid], atol=1 / 256)
    np.testing.assert_array_equal(sample.obj_map, pair.instance_masks[0, 0].numpy())


def test_waymo_fixture_lidar_gives_back_the_world_depth(tmp_path):
    pytest.importorskip("pyarrow")
    from dacsac_lite.data import waymo

    fixtures.write_waymo(tmp_path / "wod", training=0, validation=1, frames=2, height=32, width=48)
    waymo.prepare_waymo(tmp_path / "wod" / "validation", tmp_path / "out", width=48, height=32, progress=False)
    world = render_sequence(2, 32, 48, seed=50)
    seq = tmp_path / "out" / "validation_segment_0000"
    gt = fmt.read_gt(seq, 1)["depth"]
    hit = gt > 0
    assert hit.sum() > 100
    np.testing.assert_allclose(gt[hit], world.depth[1, 0].numpy()[hit], rtol=1e-5)
    np.testing.assert_allclose(fmt.read_poses(seq), world.cam_to_world.double().numpy(), atol=1e-6)
    np.testing.assert_allclose(fmt.read_intrinsics(seq), world.K.numpy(), rtol=1e-6)


def test_cityscapes_fixture_depth_is_the_world_depth(tmp_path):
    root = fixtures.write_cityscapes(tmp_path, train_snippets=0, test_snippets=1, frames=3, height=24, width=64)
    world = render_sequence(3, 24, 64, seed=50)
    stem = "berlin_000000_000001"
    depth = cityscapes.read_cityscapes_depth(root / "disparity/test/berlin" / f"{stem}_disparity.png",
                                             root / "camera/test/berlin" / f"{stem}_camera.json")  # fmt: skip
    assert depth.shape == (32, 64) and not depth[24:].any()  # the bonnet rows have no disparity
    z, d = world.depth[1, 0].numpy(), depth[:24]
    near = z < fixtures.LIDAR_RANGE
    np.testing.assert_array_equal(d > 0, near)
    # disparities are stored to 1/256 px: relative depth error at most z / (256 b f)
    bound = z[near] / (256 * fixtures.CITYSCAPES_BASELINE * float(world.K[0, 0]))
    assert (np.abs(d[near] - z[near]) / z[near] <= bound * 1.01 + 1e-6).all()


def test_full_run_kitti_fixture_end_to_end(tmp_path):
    root = fixtures.write_kitti(tmp_path / "kitti", frames=3, height=40, width=64, sceneflow_pairs=1, odometry_frames=0)
    cfg = fullrun.with_overrides(fullrun.chapter_config("kitti", "fast", progress=False),
                                 ["data.width=64", "data.height=40"])  # fmt: skip
    result = fullrun.full_run("kitti", root, tmp_path / "out", cfg, progress=False)
    assert result.steps == 3 and result.depth.ours.num_images == 3  # the Eigen test drive, not the training one
    assert result.prepared["raw"]["excluded_drives"] == 1
    for metrics in (result.depth.ours.all, result.depth.constant.all):
        assert all(np.isfinite(v) for v in metrics.values())
    assert 0.0 <= result.sceneflow["d1"]["all"] <= 100.0 and 0.0 <= result.motion_iou <= 1.0
    report = result.report()
    assert "0.114" in report and "29.8" in report and "0.813" in report  # the paper's rows
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert saved["depth"]["ours"]["abs_rel"] == pytest.approx(result.depth.ours.all["abs_rel"])


class _ChannelDepth(torch.nn.Module):
    """A stand-in model whose DepthNet returns 1 + the image's red channel (so the test sets the depth)."""

    def __init__(self) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(()))
        self.depth_net = lambda image: 1.0 + self.scale * image[:, :1]


def test_depth_evaluation_against_the_constant_baseline_by_hand():
    gt = np.zeros((20, 40))
    gt[12, 10], gt[12, 20] = 10.0, 30.0  # inside the Garg crop (rows 8..18, columns 1..37)
    image = torch.zeros(3, 20, 40)
    image[0, 12, 10], image[0, 12, 20] = 0.5, 3.5  # depth 1.5 and 4.5: the right ratio, another scale
    result = fullrun.evaluate_depth_set(_ChannelDepth(), [image], [gt], "kitti_eigen")
    assert result.ours.all["abs_rel"] < 1e-6  # per-image median scaling makes it exact
    # the constant depth scaled to the median 20: |10 - 20| / 10 and |30 - 20| / 30
    assert result.constant.all["abs_rel"] == pytest.approx((10 / 10 + 10 / 30) / 2)


def test_chapter_configs():
    paper = fullrun.chapter_config("kitti", "paper")
    assert (paper.data.width, paper.data.height, paper.model.preset) == (832, 256, "paper")
    assert paper.train.epochs == [10, 10, 10] and paper.train.batch_size == 4 and paper.train.lr == 1e-4
    waymo = fullrun.chapter_config("waymo", "paper")
    assert (waymo.data.width, waymo.data.height) == (480, 320)
    fast = fullrun.chapter_config("cityscapes", "fast")
    assert fast.model.preset == "lite" and fast.train.samples_per_epoch // fast.train.batch_size == 1
    with pytest.raises(ValueError, match="dataset"):
        fullrun.chapter_config("nuscenes")
    with pytest.raises(ValueError, match="mode"):
        fullrun.chapter_config("kitti", "huge")
