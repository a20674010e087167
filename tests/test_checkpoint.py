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
