"""`dacsac-lite demo`: it writes the dataset and both pictures, and the warps behave as the paper says."""

from __future__ import annotations

import math

import pytest
import torch

from dacsac_lite import cli
from dacsac_lite.data import format as fmt
from dacsac_lite.demo import clear_demo_output, masked_mean, photometric_error, run_demo
from dacsac_lite.outputs import UsageError


def test_photometric_error_and_masked_mean():
    a = torch.zeros(1, 3, 2, 2)
    b = a.clone()
    b[0, :, 0, 0] = torch.tensor([0.3, 0.6, 0.0])  # mean abs over RGB = 0.3
    err = photometric_error(b, a)
    assert err.shape == (1, 1, 2, 2) and abs(float(err[0, 0, 0, 0]) - 0.3) < 1e-6
    mask = torch.tensor([[[[True, True], [False, False]]]])
    assert abs(masked_mean(err, mask) - 0.15) < 1e-6
    assert math.isnan(masked_mean(err, torch.zeros_like(mask)))


def test_demo_writes_data_and_pictures(tmp_path, capsys):
    errors = run_demo(tmp_path, seed=0, progress=False, sequences=2, frames=4, height=96, width=320)
    data = tmp_path / "data"
    names = fmt.read_split(data, "train") + fmt.read_split(data, "val")
    assert len(names) == 2 and fmt.list_frames(data / names[0]) == [0, 1, 2, 3]
    for picture in ("ground_truth.png", "warps.png"):
        image = fmt.read_image(tmp_path / picture)
        assert image.shape[0] > 300 and image.shape[1] > 600 and image.std() > 0.05
    # stage 1 (camera motion only) leaves the moving cars misaligned; stage 2 (+ residual) aligns them
    assert errors["stage1_moving"] > 3 * errors["stage2_moving"]
    assert errors["stage2_moving"] < 0.05
    assert errors["stage1_static"] < 0.05
    out = capsys.readouterr().out
    assert "stage 1" in out and "stage 2" in out


def test_demo_is_a_cli_command(tmp_path):
    parser = cli.build_parser()
    args = parser.parse_args(["demo", "--out", str(tmp_path), "--seed", "3", "--no-progress"])
    assert args.seed == 3 and args.no_progress and args.func.__module__ == "dacsac_lite.demo"


def test_demo_replaces_only_its_own_output(tmp_path):
    """Finding 2 of issue 18: `demo --no-train --out DIR` used to rewrite DIR/data/train.txt of whatever was there."""
    user = tmp_path / "user"
    fmt.write_split(user / "data", "train", ["my_sequence"])
    with pytest.raises(UsageError, match="not empty"):
        clear_demo_output(user, overwrite=False)
    assert fmt.read_split(user / "data", "train") == ["my_sequence"]
    previous = tmp_path / "demo"  # a previous demo's output is the demo's own: replaced without --overwrite
    fmt.write_split(previous / "data", "train", ["synth_0000_000"])
    (previous / "warps.png").write_bytes(b"png")
    clear_demo_output(previous, overwrite=False)
    assert list(previous.iterdir()) == []
    (user / "notes.txt").write_text("keep")
    clear_demo_output(user, overwrite=True)  # --overwrite: the names the demo writes go, the rest stays
    assert [p.name for p in user.iterdir()] == ["notes.txt"]
