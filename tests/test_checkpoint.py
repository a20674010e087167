"""Checkpoints: round trip with weights_only loading, RNG states, config checks, refusal of pickles."""

import pickle
import random

import numpy as np
import pytest
import torch

from dacsac_lite.pipeline import DacsacModel
from dacsac_lite.train.checkpoint import (
    CheckpointMismatch,
    check_config,
    load_checkpoint,
    load_model,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from dacsac_lite.train.config import load_config


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return DacsacModel(preset="lite")


def _optimizer(model):
    depth, motion = model.depth_net, model.motion_net
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss = depth(torch.rand(1, 3, 64, 64)).mean() + model.height_prior + motion.ego_vector(
        torch.rand(1, 3, 64, 64), torch.ones(1, 1, 64, 64), torch.rand(1, 3, 64, 64), torch.ones(1, 1, 64, 64)
    ).sum()
    loss.backward()
    opt.step()
    return opt


def test_round_trip_restores_everything(nets, tmp_path):
    cfg = load_config(None, ["model.preset=lite"])
    opt = _optimizer(nets)
    progress = {"phase": 2, "epoch": 1, "step": 5, "global_step": 17, "done": [1]}
    path = save_checkpoint(tmp_path / "c.pt", cfg, nets, optimizer=opt, progress=progress)
    ckpt = load_checkpoint(path)
    assert ckpt["progress"] == progress
    fresh = DacsacModel(preset="lite")
    load_model(ckpt, fresh)
    assert nets.state_dict().keys() == fresh.state_dict().keys()
    assert all(torch.equal(a, fresh.state_dict()[k]) for k, a in nets.state_dict().items())
    opt2 = torch.optim.Adam(fresh.parameters(), lr=1e-3)
    opt2.load_state_dict(ckpt["optimizer"])
    s1, s2 = opt.state_dict()["state"], opt2.state_dict()["state"]
    assert s1.keys() == s2.keys() and all(torch.equal(s1[k]["exp_avg_sq"], s2[k]["exp_avg_sq"]) for k in s1)
    check_config(ckpt, cfg, resume=True)


def test_rng_state_round_trip():
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    state = rng_state()
    expected = (random.random(), np.random.rand(), np.random.randn(), torch.rand(3))
    random.seed(9), np.random.seed(9), torch.manual_seed(9)
    set_rng_state(state)
    got = (random.random(), np.random.rand(), np.random.randn(), torch.rand(3))
    assert got[:3] == expected[:3] and torch.equal(got[3], expected[3])


def test_other_config_gives_a_clear_error(nets, tmp_path):
    cfg = load_config(None, ["model.preset=lite"])
    path = save_checkpoint(tmp_path / "c.pt", cfg, nets, optimizer=_optimizer(nets), progress={"phase": 1})
    ckpt = load_checkpoint(path)
    with pytest.raises(CheckpointMismatch, match=r"train.lr: 0.0001 -> 0.001"):
        check_config(ckpt, load_config(None, ["model.preset=lite", "train.lr=1e-3"]), resume=True)
    check_config(ckpt, load_config(None, ["model.preset=lite", "train.lr=1e-3"]), resume=False)  # weights fit
    check_config(ckpt, load_config(None, ["model.preset=lite", "train.progress=false"]), resume=True)
    with pytest.raises(CheckpointMismatch, match=r"model.dam_position: 'last' -> 'none'"):
        check_config(ckpt, load_config(None, ["model.preset=lite", "model.dam_position=none"]), resume=False)


def test_half_weights_only_checkpoint(nets, tmp_path):
    cfg = load_config(None, ["model.preset=lite"])
    path = save_checkpoint(tmp_path / "w.pt", cfg, nets, half=True)
    ckpt = load_checkpoint(path)
    assert ckpt["model"]["depth_net.decoder.dispconv.conv.weight"].dtype == torch.float16
    with pytest.raises(CheckpointMismatch, match="weights-only"):
        check_config(ckpt, cfg, resume=True)
    fresh = DacsacModel(preset="lite")
    load_model(ckpt, fresh)
    w, w0 = fresh.depth_net.decoder.dispconv.conv.weight, nets.depth_net.decoder.dispconv.conv.weight
    assert w.dtype == torch.float32 and torch.allclose(w, w0, rtol=1e-3, atol=1e-4)


class _Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_arbitrary_pickles_are_refused(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"format": "dacsac-lite-checkpoint", "x": _Evil()}, f)
    torch.save({"format": "dacsac-lite-checkpoint", "x": _Evil()}, tmp_path / "evil2.pt")
    for p in (path, tmp_path / "evil2.pt"):
        with pytest.raises(ValueError, match="weights-only load failed"):
            load_checkpoint(p)
    assert "must never run" not in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"a": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="format tag"):
        load_checkpoint(tmp_path / "other.pt")


def test_export_refuses_its_own_input_and_an_existing_output(nets, tmp_path, capsys):
    """Finding 4 of issue 18: `export X X` replaced a training checkpoint with a weights-only one."""
    from dacsac_lite.cli import main

    cfg = load_config(None, ["model.preset=lite"])
    path = save_checkpoint(tmp_path / "last.pt", cfg, nets, _optimizer(nets), {"phase": 1, "epoch": 0, "step": 0,
                                                                               "global_step": 1, "done": []})
    before = path.read_bytes()
    for argv in (["export", str(path), str(path)], ["export", str(path), str(tmp_path / "." / "last.pt"), "--overwrite"]):
        assert main(argv) == 2
        assert "is the input file itself" in capsys.readouterr().err
    assert path.read_bytes() == before and "progress" in load_checkpoint(path)
    (tmp_path / "w.pt").write_bytes(b"user's file")
    assert main(["export", str(path), str(tmp_path / "w.pt")]) == 2
    assert "exists" in capsys.readouterr().err and (tmp_path / "w.pt").read_bytes() == b"user's file"
    assert main(["export", str(path), str(tmp_path / "w.pt"), "--overwrite", "--half"]) == 0
    assert "progress" not in load_checkpoint(tmp_path / "w.pt")


def test_damaged_tensors_are_refused_by_their_checksum(nets, tmp_path):
    """Finding 6 of issue 18: a checkpoint with flipped weight bytes used to load and run without a word."""
    cfg = load_config(None, ["model.preset=lite"])
    path = save_checkpoint(tmp_path / "c.pt", cfg, nets)
    assert not (tmp_path / "c.pt.tmp").exists()
    raw = bytearray(path.read_bytes())
    weights = nets.depth_net.state_dict()
    name = next(k for k, v in weights.items() if v.is_floating_point() and v.numel() > 100)
    needle = weights[name].reshape(-1)[:16].numpy().tobytes()  # these bytes are stored once, in this tensor
    at = bytes(raw).index(needle) + 5
    raw[at] ^= 0x10
    (tmp_path / "bad.pt").write_bytes(bytes(raw))
    assert torch.load(tmp_path / "bad.pt", weights_only=True)["format"] == "dacsac-lite-checkpoint"  # loads...
    with pytest.raises(ValueError, match="bad.pt is damaged"):  # ... but is refused
        load_checkpoint(tmp_path / "bad.pt")


def test_checkpoints_without_a_checksum_still_load(nets, tmp_path):
    from pathlib import Path

    for old in sorted((Path(__file__).resolve().parents[1] / "data_samples" / "checkpoints").glob("*.pt")):
        assert "model" in load_checkpoint(old)  # written before checksums existed
    cfg = load_config(None, ["model.preset=lite"])
    ckpt = torch.load(save_checkpoint(tmp_path / "c.pt", cfg, nets), weights_only=True)
    del ckpt["checksum"]
    torch.save(ckpt, tmp_path / "old.pt")
    load_model(load_checkpoint(tmp_path / "old.pt"), DacsacModel(preset="lite"))


def test_checkpoint_write_is_fsynced_before_the_rename(nets, tmp_path, monkeypatch):
    """A power loss after the rename must find the data on disk: fsync of the file, then rename, then the folder."""
    import os

    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append("replace"), real_replace(a, b))[1])
    save_checkpoint(tmp_path / "c.pt", load_config(None, ["model.preset=lite"]), nets)
    assert calls == ["fsync", "replace", "fsync"]
