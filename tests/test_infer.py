"""`dacsac-lite infer` (`dacsac_lite.infer`) on the synthetic sample, with a small untrained checkpoint
written by the real `save_checkpoint` (and the committed pretrained one where it exists)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from dacsac_lite import infer
from dacsac_lite.cli import main
from dacsac_lite.data import format as fmt
from dacsac_lite.data.synthetic import kitti_intrinsics
from dacsac_lite.train.checkpoint import save_checkpoint
from dacsac_lite.train.config import load_config
from dacsac_lite.train.trainer import build_model

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data_samples" / "synthetic"
SEQ = SAMPLE / fmt.read_split(SAMPLE, "val")[0]
# the checkpoint trained through phases 1-3 (kitti_mini_lite.pt, phase 1 only, has no residual branch to test)
PRETRAINED = sorted((ROOT / "data_samples" / "checkpoints").glob("synthetic_*.pt"))
FRAMES = 3
NET_H, NET_W = 64, 208  # network size of the test checkpoint (the sample is 128 x 416)


def _checkpoint(path: Path, phases: str = "[1, 2, 3]") -> Path:
    torch.manual_seed(0)
    cfg = load_config(None, ["model.preset=lite", f"data.height={NET_H}", f"data.width={NET_W}", f"train.phases={phases}"])
    return save_checkpoint(path, cfg, build_model(cfg))


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return _checkpoint(tmp_path_factory.mktemp("ckpt") / "lite.pt")


def _is_rigid(T: np.ndarray) -> bool:
    R = T[..., :3, :3]
    return np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-4) and np.allclose(T[..., 3, :], [0, 0, 0, 1])


def test_infer_on_the_synthetic_sample_writes_every_file_with_finite_values(ckpt, tmp_path):
    out = tmp_path / "out"
    code = main(["infer", "--checkpoint", str(ckpt), "--input", str(SEQ), "--out", str(out),
                 "--boxes", str(SEQ / "boxes"), "--max-frames", str(FRAMES)])
    assert code == 0
    names = [fmt.frame_name(i) for i in range(FRAMES)]
    assert sorted(p.name for p in (out / "depth").iterdir()) == [f"{n}.png" for n in names]
    for sub in ("motion", "inliers"):
        assert sorted(p.name for p in (out / sub).iterdir()) == [f"{n}.png" for n in names[:-1]]
    for png in [*(out / "depth").iterdir(), *(out / "motion").iterdir()]:
        assert cv2.imread(str(png)).shape == (NET_H, NET_W, 3)
    with Image.open(out / "sequence.gif") as gif:
        assert gif.n_frames == FRAMES - 1
    assert Image.open(out / "overview.png").size[0] > 800

    pred = np.load(out / "predictions.npz")
    assert pred["depth"].shape == (FRAMES, NET_H, NET_W) and (pred["depth"] > 0).all()
    assert pred["residual"].shape == (FRAMES - 1, 3, NET_H, NET_W)
    assert pred["inliers"].shape == pred["moving"].shape == (FRAMES - 1, NET_H, NET_W)
    assert ((pred["inliers"] >= 0) & (pred["inliers"] <= 1)).all()
    assert np.array_equal(pred["moving"], pred["inliers"] > 0.5)
    assert pred["ego"].shape == (FRAMES - 1, 4, 4) and _is_rigid(pred["ego"])
    for key in pred.files:
        assert np.isfinite(pred[key]).all(), key

    poses = np.loadtxt(out / "poses.txt").reshape(-1, 3, 4)
    assert poses.shape[0] == FRAMES and np.allclose(poses[0], np.eye(4)[:3])
    T01 = np.vstack([poses[1], [0, 0, 0, 1]])  # camera-to-world of frame 1 = inv(T_0->1)
    assert np.allclose(T01 @ pred["ego"][0], np.eye(4), atol=1e-5)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == names and summary["boxes"] and summary["residual_enabled"]
    assert all(summary["finite"].values()) and set(summary["finite"]) == set(pred.files)
    assert summary["network_size"] == {"height": NET_H, "width": NET_W}
    assert summary["input_size"] == {"height": 128, "width": 416}
    assert summary["K_source"] == str(SEQ / "cam.txt")
    sx, sy = (NET_W - 1) / (416 - 1), (NET_H - 1) / (128 - 1)  # resize keeps the outer pixel centres
    K = fmt.read_intrinsics(SEQ)
    assert np.allclose(summary["K"], np.diag([sx, sy, 1.0]) @ K, atol=1e-4)
    assert len(summary["ego_motion"]) == FRAMES - 1 and summary["ego_motion"][0]["from"] == names[0]
    assert np.allclose(summary["ego_motion"][1]["T"], pred["ego"][1], atol=1e-6)
    assert summary["moving_pixels"] == [int(m.sum()) for m in pred["moving"]]


def test_infer_on_a_video_without_boxes(ckpt, tmp_path):
    video = tmp_path / "clip.mp4"
    frames = [cv2.imread(str(SEQ / f"{fmt.frame_name(i)}.png")) for i in range(FRAMES)]
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (416, 128))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    summary = infer.run_infer(ckpt, video, tmp_path / "out", video="mp4")
    out = tmp_path / "out"
    assert summary["frames"] == [fmt.frame_name(i) for i in range(FRAMES)]
    assert not summary["boxes"] and not (out / "inliers").exists() and "moving_pixels" not in summary
    assert summary["K_source"] == "KITTI-like default for 416x128"
    sx, sy = (NET_W - 1) / (416 - 1), (NET_H - 1) / (128 - 1)
    assert np.allclose(summary["K"], np.diag([sx, sy, 1.0]) @ kitti_intrinsics(128, 416).numpy(), atol=1e-4)
    assert set(np.load(out / "predictions.npz").files) == {"depth", "residual", "ego"}
    assert all(summary["finite"].values())
    capture = cv2.VideoCapture(str(out / "sequence.mp4"))
    assert capture.isOpened() and int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES - 1
    capture.release()


def test_K_file_and_phase_one_checkpoint(tmp_path):
    ckpt = _checkpoint(tmp_path / "phase1.pt", phases="[1]")
    K = np.array([[200.0, 0, 200], [0, 210.0, 60], [0, 0, 1]])
    np.savetxt(tmp_path / "K.txt", K)
    summary = infer.run_infer(ckpt, SEQ, tmp_path / "out", K_file=tmp_path / "K.txt", max_frames=2)
    sx, sy = (NET_W - 1) / (416 - 1), (NET_H - 1) / (128 - 1)
    assert summary["K_source"] == str(tmp_path / "K.txt")
    assert np.allclose(summary["K"], np.diag([sx, sy, 1.0]) @ K, atol=1e-4)
    assert not summary["residual_enabled"]  # phase 1 never trains the residual branch: it stays off
    assert np.count_nonzero(np.load(tmp_path / "out" / "predictions.npz")["residual"]) == 0


def test_bad_inputs_are_named(ckpt, tmp_path):
    with pytest.raises(FileNotFoundError, match="input not found"):
        infer.run_infer(ckpt, tmp_path / "nothing", tmp_path / "out")
    (tmp_path / "one").mkdir()
    fmt.write_image(tmp_path / "one" / "a.png", np.zeros((20, 30, 3)))
    with pytest.raises(ValueError, match="at least 2"):
        infer.run_infer(ckpt, tmp_path / "one", tmp_path / "out")
    (tmp_path / "boxes").mkdir()
    with pytest.raises(FileNotFoundError, match="no box file of any frame"):
        infer.run_infer(ckpt, SEQ, tmp_path / "out", boxes=tmp_path / "boxes", max_frames=2)
    (tmp_path / "K.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="3x3"):
        infer.run_infer(ckpt, SEQ, tmp_path / "out", K_file=tmp_path / "K.txt", max_frames=2)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        infer.run_infer(tmp_path / "missing.pt", SEQ, tmp_path / "out")


@pytest.mark.skipif(not PRETRAINED, reason="no pretrained checkpoint in data_samples/checkpoints/")
def test_pretrained_checkpoint_on_the_sample(tmp_path):
    summary = infer.run_infer(PRETRAINED[0], SEQ, tmp_path / "out", boxes=SEQ / "boxes", max_frames=FRAMES)
    assert summary["residual_enabled"] and summary["boxes"]  # trained through phases 1-3
    assert all(summary["finite"].values()) and set(summary["finite"]) == {"depth", "residual", "ego", "inliers", "moving"}
    assert (tmp_path / "out" / "sequence.gif").is_file() and (tmp_path / "out" / "overview.png").is_file()


def test_bad_fps_and_max_frames_are_refused_before_anything_is_written(ckpt, tmp_path, capsys):
    """Finding 6 of issue 18: `--fps 0` died with a ZeroDivisionError after writing half its outputs,
    `--max-frames -1` silently dropped the last frame."""
    from dacsac_lite.cli import main

    for flag, value in (("--fps", "0"), ("--fps", "nan"), ("--max-frames", "-1"), ("--max-frames", "0")):
        with pytest.raises(SystemExit) as exit_info:
            main(["infer", "--checkpoint", str(ckpt), "--input", str(SEQ), "--out", str(tmp_path / "out"), flag, value])
        assert exit_info.value.code == 2 and f"argument {flag}: must be a positive" in capsys.readouterr().err
    with pytest.raises(ValueError, match="fps must be a positive finite number"):
        infer.run_infer(ckpt, SEQ, tmp_path / "out", fps=0.0)
    with pytest.raises(ValueError, match="max_frames must be a positive integer"):
        infer.run_infer(ckpt, SEQ, tmp_path / "out", max_frames=-1)
    assert not (tmp_path / "out").exists()


def test_a_model_whose_field_lives_in_the_boxes_moves_only_their_pixels(tmp_path, capsys):
    torch.manual_seed(0)
    box_options = ["model.rigid_boxes=true", "model.motion_mask=true", "model.box_search=true",
                   "model.box_owner=depth", "model.search_mask=true", "model.search_weight=3", "model.search_margin=0.01"]
    cfg = load_config(None, ["model.preset=lite", f"data.height={NET_H}", f"data.width={NET_W}", *box_options])
    path = save_checkpoint(tmp_path / "boxes.pt", cfg, build_model(cfg))
    frames = infer.load_frames(SEQ, (NET_H, NET_W), box_dir=SEQ / "boxes", max_frames=FRAMES)
    model, _ = infer.model_from_checkpoint(infer.load_checkpoint(path), torch.device("cpu"))
    pred = infer.predict(model, frames, residual_enabled=True, device=torch.device("cpu"))
    inside = torch.zeros(FRAMES - 1, NET_H, NET_W, dtype=torch.bool)
    for t in range(FRAMES - 1):
        for x0, y0, x1, y1 in frames.boxes[t].tolist():
            inside[t, int(y0) : int(y1) + 2, int(x0) : int(x1) + 2] = True
    moved = pred.residual.norm(dim=1) > 0
    assert moved.any() and not (moved & ~inside).any()  # the search moves some box pixels, nothing outside a box
    summary = infer.run_infer(path, SEQ, tmp_path / "out", max_frames=FRAMES)  # no boxes: no object motion
    assert "no --boxes were given: it is zero" in capsys.readouterr().out
    assert summary["residual_enabled"] and not np.load(tmp_path / "out" / "predictions.npz")["residual"].any()
