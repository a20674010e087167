"""The shipped KITTI checkpoint `data_samples/checkpoints/kitti_mini_lite.pt` (issue 17) on the 20 real KITTI raw
frames of `../shared/real/kitti_raw_mini`: its depth numbers are those of `data_samples/checkpoints/README.md`,
the direction of its ego-motion, and its trajectory on a generated KITTI odometry sequence next to a
constant-velocity line.

Depth: Eigen protocol (Garg crop, 1e-3..80 m, per-image median scaling) against the Velodyne scans projected at
the raw size (`kitti.eigen_test_gt`, Monodepth2's ground truth), on the frames the checkpoint trained on (0-14)
and on the 5 it never saw (15-19, `kitti_mini_heldout.txt`, which `prepare kitti --static-frames` left out of its
training data), next to a constant depth under the same scaling: the path chapter 09 evaluates with
(`fullrun.evaluate_depth_set`). Ego-motion: `infer.load_frames` + `infer.predict` on the prepared sequence, what
`dacsac-lite infer` runs before it writes `poses.txt`.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from dacsac_lite import fullrun, infer
from dacsac_lite.data import fixtures, kitti
from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.eval.odometry import chain_relative_poses
from dacsac_lite.train.config import RUNTIME_FIELDS, flatten, load_config, to_dict
from dacsac_lite.train.trainer import load_trained_model

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "real" / "kitti_raw_mini"
CHECKPOINTS = REPO / "data_samples" / "checkpoints"
CHECKPOINT = CHECKPOINTS / "kitti_mini_lite.pt"
HELDOUT = CHECKPOINTS / "kitti_mini_heldout.txt"  # static-frames format: the frames prepare left out of training
DRIVE = "2011_09_26/2011_09_26_drive_0000_sync"
# data_samples/checkpoints/README.md, "KITTI mini" table: (checkpoint AbsRel, constant depth AbsRel)
README_ABS_REL = {"train": (0.2187, 0.3786), "held-out": (0.2334, 0.3502)}
README_LAST_Z = 3.184  # camera z of the last pose of `dacsac-lite infer`'s poses.txt (network units)
README_ODOMETRY = (0.0149, 2.8276, 2.0618)  # (snippet ATE, t_err %, r_err deg/100 m) on the generated sequence
README_ODOMETRY_LINE = (0.0227, 7.0731, 0.5093)  # the same of the constant-velocity line
README_SYNTHETIC_LAST_Z = 1.204  # the same for synthetic_lite.pt (the reference checkpoint, zero-shot)

pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/real/kitti_raw_mini not present")


@pytest.fixture(scope="module")
def shipped():
    torch.manual_seed(0)
    return load_trained_model(CHECKPOINT)


def _frames(subset: str) -> list[int]:
    heldout = sorted(frame for _, frame in kitti.read_static_frames(HELDOUT))
    every = kitti.Drive(REAL / DRIVE).frames(2)
    return heldout if subset == "held-out" else [f for f in every if f not in heldout]


def test_it_was_trained_with_configs_kitti_mini(shipped):
    """The README's command: every setting of the checkpoint's run is configs/kitti_mini.yaml's (runtime ones aside)."""
    _, cfg = shipped
    saved, config = flatten(to_dict(cfg)), flatten(to_dict(load_config(REPO / "configs" / "kitti_mini.yaml")))
    differ = {k for k in saved if saved[k] != config[k] and k not in RUNTIME_FIELDS}
    assert differ == set(), differ
    assert cfg.train.freeze == ["motion_encoder", "ego_decoder"] and cfg.train.phases == [1]


def test_the_held_out_frames_are_the_last_five():
    assert _frames("held-out") == [15, 16, 17, 18, 19]
    assert _frames("train") == list(range(15))


@pytest.mark.parametrize("subset", sorted(README_ABS_REL))
def test_depth_abs_rel_is_the_readmes(shipped, subset, tmp_path):
    model, cfg = shipped
    split = tmp_path / "split.txt"
    split.write_text("".join(f"{DRIVE} {f:010d} l\n" for f in _frames(subset)))
    gts = kitti.eigen_test_gt(REAL, split)
    images = [fullrun.network_input(f.image, f.K, cfg) for f in kitti.eigen_test_frames(REAL, split)]
    result = fullrun.evaluate_depth_set(model, images, gts, "kitti_eigen")
    ours, constant = result.ours.all["abs_rel"], result.constant.all["abs_rel"]
    assert (ours, constant) == pytest.approx(README_ABS_REL[subset], abs=1e-3)
    assert ours <= 0.7 * constant  # issue 17's target


def test_readme_states_these_numbers():
    text = (CHECKPOINTS / "README.md").read_text()
    for ours, constant in README_ABS_REL.values():
        assert f"{ours:.4f}" in text and f"{constant:.4f}" in text
    assert f"{README_LAST_Z:.2f}" in text
    for ate, t_err, r_err in (README_ODOMETRY, README_ODOMETRY_LINE):
        assert f"{ate:.4f}" in text and f"{t_err:.2f}" in text and f"{r_err:.2f}" in text


def _last_camera_z(model, cfg, out: Path) -> np.ndarray:
    kitti.prepare_kitti_raw(REAL, out, width=cfg.data.width, height=cfg.data.height, depth=False, progress=False)
    frames = infer.load_frames(out / "2011_09_26_drive_0000_sync_02", (cfg.data.height, cfg.data.width))
    pred = infer.predict(model, frames, residual_enabled=False, device=torch.device("cpu"))
    return chain_relative_poses(pred.ego.double().numpy())[:, 2, 3]  # camera z of every frame, frame 0 at 0


def test_ego_motion_is_the_readmes(shipped, tmp_path):
    z = _last_camera_z(*shipped, tmp_path)
    assert z[-1] == pytest.approx(README_LAST_Z, abs=1e-3)


def test_ego_motion_drives_forwards(shipped, tmp_path):
    """The car creeps forwards (LiDAR): the camera's z grows at every frame (the previous checkpoint drove backwards)."""
    z = _last_camera_z(*shipped, tmp_path)
    assert z[-1] > 0 and np.all(np.diff(z) > 0), z


def test_the_synthetic_reference_checkpoint_drives_forwards_on_these_frames(tmp_path):
    """README, "KITTI mini": `synthetic_lite.pt`, never trained on a real image, moves the camera forwards at every
    frame of the drive (`kitti_mini_lite.pt` keeps its ego-motion network frozen, and with it the direction)."""
    torch.manual_seed(0)
    z = _last_camera_z(*load_trained_model(CHECKPOINTS / "synthetic_lite.pt"), tmp_path)
    assert z[-1] == pytest.approx(README_SYNTHETIC_LAST_Z, abs=1e-3)
    assert np.all(np.diff(z) > 0), z


def test_on_a_generated_odometry_sequence_it_beats_a_constant_velocity_line(shipped, tmp_path):
    """Issue 17: on a KITTI odometry sequence in the layout `prepare kitti-odometry` reads (generated: a synthetic
    street of 115 frames, 118 m, enough for the devkit's 100 m segments), the 7-DoF-aligned trajectory is closer
    to the ground truth than a constant-velocity line in snippet ATE and t_err; r_err is not (the street is
    straight, its only turning the camera's weave, and the line never turns). README numbers."""
    model, cfg = shipped
    size = {"height": cfg.data.height, "width": cfg.data.width}
    fixtures.write_kitti_odometry_sequence(tmp_path / "raw", "09", render_sequence(115, **size, seed=200))
    kitti.prepare_kitti_odometry(tmp_path / "raw", tmp_path / "run" / "odometry", ["09"], **size, progress=False)
    ours = fullrun.kitti_odometry(model, tmp_path / "run")["09"]
    line = ours.pop("constant_velocity")
    for r, want in ((ours, README_ODOMETRY), (line, README_ODOMETRY_LINE)):
        assert (r["ate"]["mean"], r["t_err"], r["r_err"]) == pytest.approx(want, abs=1e-3)
    assert ours["ate"]["mean"] < line["ate"]["mean"] and ours["t_err"] < line["t_err"]
