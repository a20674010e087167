"""`dacsac-lite eval depth|sceneflow|motionseg|vo` over files (dacsac_lite.eval.cli)."""

import json

import cv2
import numpy as np
import pytest

from dacsac_lite.cli import main
from dacsac_lite.data import sceneflow_maps
from dacsac_lite.eval import motionseg, odometry


def _run(capsys, argv):
    assert main(argv) == 0
    return capsys.readouterr().out


def test_eval_depth_json_and_table(tmp_path, capsys):
    np.savez(tmp_path / "gt.npz", data_0=np.full((4, 6), 10.0), data_1=np.full((6, 8), 20.0))  # maps of two sizes
    np.save(tmp_path / "pred.npy", np.stack([np.full((3, 4), 1.0), np.full((3, 4), 1.1)]))
    argv = ["eval", "depth", "--pred", str(tmp_path / "pred.npy"), "--gt", str(tmp_path / "gt.npz"),
            "--protocol", "waymo", "--no-median-scaling"]
    out = json.loads(_run(capsys, argv + ["--json"]))
    # image 1: |10 - 1| / 10 = 0.9; image 2: |20 - 1.1| / 20 = 0.945; mean 0.9225
    assert out["all"]["abs_rel"] == pytest.approx(0.9225) and out["num_images"] == 2
    text = _run(capsys, argv)
    assert "AbsRel" in text and "RMSE log" in text and "0.922" in text
    np.savez(tmp_path / "disp.npz", disp=np.full((2, 3, 4), 0.1))  # disparity 0.1 -> depth 10
    out = json.loads(_run(capsys, ["eval", "depth", "--pred", str(tmp_path / "disp.npz"), "--gt",
                                   str(tmp_path / "gt.npz"), "--protocol", "waymo", "--json"]))
    assert out["all"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)  # median scaling absorbs the scale of image 2
    assert out["scale_median"] == pytest.approx(1.5)  # ratios 1 and 2


def test_eval_sceneflow(tmp_path, capsys):
    name = "000000_10.png"
    full = np.ones((2, 3), dtype=bool)
    gt = sceneflow_maps.SceneFlowFrame(np.full((2, 3), 40.0), full, np.full((2, 3), 20.0), full,
                                  np.stack([np.full((2, 3), 10.0), np.zeros((2, 3))]), full)
    g = tmp_path / "training"
    sceneflow_maps.write_disparity_png(g / "disp_occ_0" / name, gt.disp0)
    sceneflow_maps.write_disparity_png(g / "disp_occ_1" / name, gt.disp1)
    sceneflow_maps.write_flow_png(g / "flow_occ" / name, gt.flow)
    (g / "obj_map").mkdir()
    cv2.imwrite(str(g / "obj_map" / name), np.array([[0, 0, 1], [0, 0, 1]], dtype=np.uint8))
    est = sceneflow_maps.SceneFlowFrame(np.array([[40.0, 45.0, 45.0], [40.0, 40.0, 40.0]]), full, gt.disp1, full, gt.flow, full)
    sceneflow_maps.write_frame(tmp_path / "pred", name, est)
    argv = ["eval", "sceneflow", "--pred", str(tmp_path / "pred"), "--gt", str(g)]
    out = json.loads(_run(capsys, argv + ["--json"]))
    assert out["d1"] == pytest.approx({"bg": 25.0, "fg": 50.0, "all": 100 / 3})  # outliers (0,1) bg, (0,2) fg
    assert out["d2"]["all"] == 0.0 and out["sf"]["all"] == pytest.approx(100 / 3)
    text = _run(capsys, argv)
    assert "D1" in text and "D2" in text and "33.33" in text


def test_eval_motionseg(tmp_path, capsys):
    ids = np.zeros((6, 10), dtype=np.int64)
    ids[1:3, 1:4] = 1
    ids[2:5, 6:9] = 2
    pred = ids > 0
    pred[2, 1:4] = False  # object 1: IoU 3 / 6; object 2: 1
    motionseg.write_mask_png(tmp_path / "gt" / "a.png", ids)
    motionseg.write_mask_png(tmp_path / "pred" / "a.png", pred.astype(np.uint8) * 255)
    out = json.loads(_run(capsys, ["eval", "motionseg", "--pred", str(tmp_path / "pred"), "--gt",
                                   str(tmp_path / "gt"), "--json"]))
    assert out == {"mean_iou": pytest.approx(0.75), "num_objects": 2, "num_images": 1}
    assert "mean IoU" in _run(capsys, ["eval", "motionseg", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt")])


def test_eval_vo(tmp_path, capsys):
    gt = np.tile(np.eye(4), (1001, 1, 1))
    gt[:, 2, 3] = np.arange(1001.0)  # straight 1 km
    pred = gt.copy()
    pred[:, :3, 3] *= 3.0
    odometry.write_pose_file(tmp_path / "09.txt", gt)
    odometry.write_pose_file(tmp_path / "09_pred.txt", pred)
    argv = ["eval", "vo", "--gt", str(tmp_path / "09.txt"), "--pred", str(tmp_path / "09_pred.txt")]
    out = json.loads(_run(capsys, argv + ["--json"]))["09"]
    assert out["t_err"] == pytest.approx(0.0, abs=1e-8) and out["num_segments"] == 440
    assert out["ate"]["mean"] == pytest.approx(0.0, abs=1e-12) and out["ate"]["num_snippets"] == 997
    out6 = json.loads(_run(capsys, argv + ["--align", "6dof", "--json"]))["09"]
    assert out6["t_err"] > 200.0  # scale 3 kept: about 200 %
    text = _run(capsys, argv)
    assert "t_err (%)" in text and "r_err (deg/100m)" in text and "ATE" in text


def test_eval_missing_files_named(tmp_path, capsys):
    assert main(["eval", "depth", "--pred", str(tmp_path / "nope.npy"), "--gt", str(tmp_path / "gt.npz")]) == 1
    assert capsys.readouterr().err == f"dacsac-lite: error: missing prediction file: {tmp_path / 'nope.npy'}\n"


class _Payload:
    """Pickles to a call that writes a marker file: what a hostile object array in an .npz can hold."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_eval_depth_never_unpickles(tmp_path, capsys):
    """Finding 1: `--gt` / `--obj-masks` of object arrays are refused, and their payload never runs."""
    np.save(tmp_path / "pred.npy", np.ones((1, 3, 4)))
    np.savez(tmp_path / "good.npz", data=np.full((1, 3, 4), 2.0))
    marker = tmp_path / "payload_ran"
    hostile = np.empty(1, dtype=object)
    hostile[0] = _Payload(marker)
    np.savez(tmp_path / "evil.npz", data=hostile)
    base = ["eval", "depth", "--pred", str(tmp_path / "pred.npy"), "--protocol", "waymo", "--json"]
    evil, good = str(tmp_path / "evil.npz"), str(tmp_path / "good.npz")
    for argv in (["--gt", evil], ["--gt", good, "--obj-masks", evil]):
        assert main(base + argv) == 1
        err = capsys.readouterr().err
        assert "pickled object array" in err and "never loads" in err and err.count("\n") == 1
    assert not marker.exists()
    assert json.loads(_run(capsys, base + ["--gt", str(tmp_path / "good.npz")]))["num_images"] == 1  # [N,H,W]
    np.savez(tmp_path / "eigen.npz", depth_0000=np.full((3, 4), 2.0))  # `prepare kitti --eigen-test`'s layout
    out = json.loads(_run(capsys, base + ["--gt", str(tmp_path / "eigen.npz"), "--no-median-scaling"]))
    assert out["all"]["abs_rel"] == pytest.approx(0.5)  # |2 - 1| / 2
