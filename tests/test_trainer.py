"""The trainer: phase freezing, the residual switch of phase 1, resume equivalence, skipped steps, clipping.

That a short run learns (photometric loss and validation AbsRel fall) is checked on the demo's run,
tests/test_demo_train.py.
"""

import pytest
import torch

from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.train import trainer as trainer_module
from dacsac_lite.train.checkpoint import CheckpointMismatch
from dacsac_lite.train.config import load_config
from dacsac_lite.train.runlog import read_log
from dacsac_lite.train.trainer import Trainer


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    write_dataset(root, num_sequences=2, num_frames=5, height=40, width=64, seed=0, progress=False)
    return root


def tiny(root, out, *overrides):
    """1-step epochs of one 2-frame snippet at 40x64 with the lite networks; no validation unless asked."""
    return load_config(None, [
        f"data.root={root}", "data.height=40", "data.width=64", "data.snippet_length=2", "data.val_split=none",
        "model.preset=lite", "train.batch_size=1", "train.samples_per_epoch=1", "train.progress=false",
        f"train.out_dir={out}",
        *overrides,
    ])


def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_phase1_never_runs_the_residual_branch(data_root, tmp_path):
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[1, 3]", "train.epochs=[1, 0, 1]"))
    calls = []
    tr.model.motion_net.residual_decoder.register_forward_hook(lambda *a: calls.append(tr.progress["phase"]))
    before = snapshot(tr.model.motion_net.residual_decoder)
    tr.run_phase(1)
    assert calls == [] and all(p.grad is None for p in tr.model.motion_net.residual_decoder.parameters())
    assert all(torch.equal(v, before[k]) for k, v in tr.model.motion_net.residual_decoder.state_dict().items())
    tr.run_phase(3)  # the hook does fire when the branch is on
    assert calls and set(calls) == {3}


def test_phase2_trains_motion_only(data_root, tmp_path):
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[2]", "train.epochs=[0, 2, 0]"))
    depth, motion, prior = snapshot(tr.model.depth_net), snapshot(tr.model.motion_net), tr.model.height_prior.item()
    tr.fit()
    assert tr.progress["global_step"] == 2
    for k, v in tr.model.depth_net.state_dict().items():  # parameters and batch-norm statistics
        assert torch.equal(v, depth[k]), f"phase 2 changed DepthNet's {k}"
    assert tr.model.height_prior.item() == prior
    changed = [k for k, v in tr.model.motion_net.state_dict().items() if not torch.equal(v, motion[k])]
    assert any(k.startswith("residual_decoder.") for k in changed)
    assert any(k.startswith("ego_decoder.") for k in changed) and any(k.startswith("encoder.") for k in changed)


def test_data_scales_cycle_the_batch_size_over_the_steps(data_root, tmp_path, monkeypatch):
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[1]", "train.epochs=[5, 0, 0]", "data.scales=[1.0, 0.85]",
                       "data.augment=false"))
    sizes, train_step = [], tr.train_step

    def recording_step(net, phase, params, opt, batch):
        sizes.append((tuple(batch["images"].shape[-2:]), float(batch["K"][0, 0, 0])))
        return train_step(net, phase, params, opt, batch)

    monkeypatch.setattr(tr, "train_step", recording_step)
    tr.fit()
    focal = sizes[0][1]
    assert [s for s, _ in sizes] == [(40, 64), (34, 54), (40, 64), (34, 54), (40, 64)]
    assert sizes[1][1] == pytest.approx(focal * 53 / 63, rel=1e-6)  # K of the resized frames: outer centres kept
    with pytest.raises(ValueError, match="data.scales"):
        tiny(data_root, tmp_path, "data.scales=[1.0, 1.5]")
    with pytest.raises(ValueError, match="smaller than 16"):
        tiny(data_root, tmp_path, "data.scales=[0.3]")


def test_data_scale_range_sets_the_zoom_of_the_augmentation(data_root, tmp_path):
    """data.scale_range: the training snippets' focal length grows by the drawn zoom, in [1, 1.15] by default,
    not at all with [1, 1]; a range that shrinks is refused."""
    from dacsac_lite.train.trainer import build_dataset

    def focal_ratios(*overrides):
        cfg = tiny(data_root, tmp_path, *overrides)
        plain, augmented = build_dataset(cfg, "train", train=False), build_dataset(cfg, "train", train=True)
        return [float(augmented[i]["K"][1, 1] / plain[i]["K"][1, 1]) for i in range(len(plain))]

    zooms = focal_ratios()
    assert all(1.0 <= z <= 1.15 + 1e-6 for z in zooms) and max(zooms) > 1.01
    assert focal_ratios("data.scale_range=[1.0, 1.0]") == pytest.approx([1.0] * len(zooms))
    with pytest.raises(ValueError, match="data.scale_range"):
        tiny(data_root, tmp_path, "data.scale_range=[0.9, 1.0]")


def test_freeze_leaves_the_motion_network_untrained(data_root, tmp_path):
    """train.freeze (fine-tuning DepthNet only): phase 1 changes DepthNet, not one number of MotionNet."""
    freeze = "train.freeze=[motion_encoder, ego_decoder]"
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[1]", "train.epochs=[2, 0, 0]", freeze))
    depth, motion = snapshot(tr.model.depth_net), snapshot(tr.model.motion_net)
    tr.fit()
    assert all(torch.equal(v, motion[k]) for k, v in tr.model.motion_net.state_dict().items())
    assert any(not torch.equal(v, depth[k]) for k, v in tr.model.depth_net.state_dict().items())
    with pytest.raises(ValueError, match="nothing to train"):
        tiny(data_root, tmp_path, "train.phases=[2]", "train.freeze=[motion_encoder, ego_decoder, residual_decoder]")
    with pytest.raises(ValueError, match="train.freeze"):
        tiny(data_root, tmp_path, "train.freeze=[decoder]")


def test_resume_gives_the_same_weights(data_root, tmp_path):
    over = ("train.phases=[1, 2]", "train.epochs=[2, 2, 0]", "data.augment=true", "data.box_margin=0.1")
    straight = Trainer(tiny(data_root, tmp_path / "a", *over))
    straight.fit()
    first = Trainer(tiny(data_root, tmp_path / "b", *over))
    first.fit(max_steps=3)  # stops inside phase 2, after one Adam step of it
    assert first.progress == {"phase": 2, "epoch": 1, "step": 0, "global_step": 3, "done": [1]}
    resumed = Trainer(tiny(data_root, tmp_path / "b", *over), resume=tmp_path / "b" / "last.pt")
    resumed.fit()
    assert resumed.progress["global_step"] == straight.progress["global_step"] == 4
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed run differs from the uninterrupted one"
    steps = [r["global_step"] for r in read_log(tmp_path / "b" / "log.jsonl") if r["kind"] == "train"]
    assert steps == [1, 2, 3, 4]  # the log has no duplicates after resuming
    with pytest.raises(CheckpointMismatch, match="train.lr"):
        Trainer(tiny(data_root, tmp_path / "c", *over, "train.lr=1e-3"), resume=tmp_path / "b" / "last.pt")


def test_non_finite_loss_skips_the_step(data_root, tmp_path, monkeypatch):
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[1]", "train.epochs=[1, 0, 0]"))
    real = trainer_module.objective

    def broken(outputs, batch, weights, options=None):
        total, terms = real(outputs, batch, weights, options)
        return total * float("nan"), terms

    monkeypatch.setattr(trainer_module, "objective", broken)
    before = snapshot(tr.model)
    tr.fit()
    assert all(torch.equal(v, before[k]) for k, v in tr.model.state_dict().items())
    records = read_log(tmp_path / "log.jsonl")
    assert [r["kind"] for r in records] == ["skip"] and records[0]["reason"] == "non-finite loss (total=nan)"
    assert set(records[0]["terms"]) == {"p", "g", "s", "h"}


def test_gradient_clipping_limits_the_update(data_root, tmp_path):
    def update(clip):
        tr = Trainer(tiny(data_root, tmp_path / str(clip), "train.phases=[1]", "train.epochs=[1, 0, 0]",
                          "train.lr=1e-2", f"train.grad_clip={clip}"))
        w0 = tr.model.depth_net.decoder.dispconv.conv.weight.detach().clone()
        tr.fit()
        norm = read_log(tmp_path / str(clip) / "log.jsonl")[0]["grad_norm"]
        return (tr.model.depth_net.decoder.dispconv.conv.weight - w0).abs().max().item(), norm

    free, norm = update(0.0)
    clipped, norm_clipped = update(1e-12)
    assert norm == pytest.approx(norm_clipped) and norm > 1e-6  # the logged norm is the one before clipping
    # Adam's first step moves each weight by lr * g / (|g| + eps): about lr unclipped, << lr with |g| ~ 1e-12
    assert free > 5e-3 and clipped < 1e-4


def test_bf16_needs_cuda(data_root, tmp_path):
    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(ValueError, match="bf16"):
        Trainer(tiny(data_root, tmp_path, "train.bf16=true", "train.device=cpu"))


def test_an_empty_validation_split_means_no_validation(tmp_path):
    root = tmp_path / "data"
    write_dataset(root, num_sequences=1, num_frames=3, height=40, width=64, seed=0, progress=False)
    (root / "val.txt").write_text("\n")
    tr = Trainer(tiny(root, tmp_path / "run", "data.val_split=val", "train.phases=[1]", "train.epochs=[1, 0, 0]"))
    assert tr.val_set is None
    assert tr.fit() == {}
    assert not [r for r in read_log(tmp_path / "run" / "log.jsonl") if r["kind"] == "val"]


def _tiny_argv(root, out):
    sets = ["data.height=40", "data.width=64", "data.snippet_length=2", "data.val_split=none", "model.preset=lite",
            "train.batch_size=1", "train.samples_per_epoch=1", "train.phases=[1]", f"data.root={root}"]
    return ["train", "--no-progress", "--out", str(out), *[a for s in sets for a in ("--set", s)]]


def test_train_never_clobbers_a_previous_run(data_root, tmp_path, capsys):
    """Finding 3 of issue 18: `train --out DIR` on a finished run overwrote last.pt, config.yaml and mixed log.jsonl."""
    from dacsac_lite.cli import main

    out = tmp_path / "run"
    argv = _tiny_argv(data_root, out) + ["--set", "train.epochs=[1, 0, 0]"]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(argv) == 2  # again, without --resume or --overwrite
    err = capsys.readouterr().err
    assert "not empty" in err and f"--resume {out / 'last.pt'}" in err and err.count("\n") == 1
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert main(argv + ["--resume", str(out / "last.pt")]) == 0  # continuing the run there is allowed
    (out / "notes.txt").write_text("mine")
    assert main(argv + ["--overwrite"]) == 0  # a new run: the old run's files go, the user's stay
    steps = [r["global_step"] for r in read_log(out / "log.jsonl")]
    assert steps == [1] and (out / "notes.txt").read_text() == "mine"


def test_diverging_run_stops_with_one_line_and_keeps_the_last_good_checkpoint(data_root, tmp_path, capsys):
    """Finding 5 of issue 18: lr=10 crashed at step 2 in an input check (height_prior must be one positive finite
    number) with a traceback and no checkpoint; now the bad steps are skipped and logged, and the run stops."""
    from dacsac_lite.cli import main

    out = tmp_path / "run"
    argv = _tiny_argv(data_root, out) + ["--set", "train.epochs=[20, 0, 0]", "--set", "train.lr=10"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("dacsac-lite: error: training diverged: 5 steps in a row skipped, the last at step 6")
    assert "height_prior" in err and f"{out / 'last.pt'} (step 1)" in err and err.count("\n") == 1
    log = read_log(out / "log.jsonl")
    assert [r["kind"] for r in log] == ["train"] + ["skip"] * 5
    assert all("height_prior" in r["reason"] for r in log[1:])
    from dacsac_lite.train.checkpoint import load_checkpoint

    assert load_checkpoint(out / "last.pt")["progress"]["global_step"] == 1  # not overwritten during the streak


def test_a_loss_growing_by_orders_of_magnitude_warns(data_root, tmp_path):
    """Finding 5 of issue 18: lr=0.1 diverged to a loss of 3.8e8 without a word."""
    tr = Trainer(tiny(data_root, tmp_path, "train.phases=[1]", "train.epochs=[1, 0, 0]"))
    tr._watch_loss({"phase": 1, "global_step": 1}, 2.0)
    tr._watch_loss({"phase": 1, "global_step": 2}, 1.0)
    tr._watch_loss({"phase": 1, "global_step": 3}, 999.0)  # < 1000 x the lowest: quiet
    with pytest.warns(RuntimeWarning, match="step 4 .*loss 3.8e\\+08 is 3.8e\\+08 times the lowest"):
        tr._watch_loss({"phase": 1, "global_step": 4}, 3.8e8)
    tr._watch_loss({"phase": 1, "global_step": 5}, 4e8)  # once a phase
    assert [r["kind"] for r in read_log(tmp_path / "log.jsonl")] == ["warn"]


def test_one_loader_for_every_checkpoint_needs_no_imagenet_file(tmp_path):
    """A checkpoint whose config names an ImageNet file loads where that file is missing (its weights are inside)."""
    from dacsac_lite.train.checkpoint import load_checkpoint, save_checkpoint
    from dacsac_lite.train.trainer import build_model, load_trained_model, model_from_checkpoint

    cfg = load_config(None, ["model.preset=lite"])
    torch.manual_seed(0)
    model = build_model(cfg)
    named = load_config(None, ["model.preset=lite", f"model.imagenet_weights={tmp_path / 'gone.pth'}"])
    path = save_checkpoint(tmp_path / "w.pt", named, model)
    loaded, loaded_cfg = load_trained_model(path)
    again, _ = model_from_checkpoint(load_checkpoint(path))
    assert loaded_cfg.model.imagenet_weights is None and not loaded.training
    for a, b, c in zip(model.state_dict().values(), loaded.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_make_optimizer_is_adam_of_section_4_1_with_the_fused_kernel():
    """Three steps of `make_optimizer` on a hand-made quadratic equal Adam's update rule written out (1e-6)."""
    cfg = load_config(None, ["train.lr=0.1", "train.betas=[0.8,0.9]"])
    w = torch.nn.Parameter(torch.tensor([1.0, -2.0, 3.0]))
    opt = trainer_module.make_optimizer([w], cfg.train)
    assert opt.defaults["fused"] and opt.defaults["lr"] == 0.1 and opt.defaults["betas"] == (0.8, 0.9)
    x, m, v = torch.tensor([1.0, -2.0, 3.0]), torch.zeros(3), torch.zeros(3)
    for t in range(1, 4):
        opt.zero_grad()
        (w**2).sum().backward()  # gradient 2 w
        opt.step()
        g = 2 * x
        m, v = 0.8 * m + 0.2 * g, 0.9 * v + 0.1 * g**2
        x = x - 0.1 * (m / (1 - 0.8**t)) / ((v / (1 - 0.9**t)).sqrt() + 1e-8)
    assert torch.allclose(w.detach(), x, atol=1e-6)
    assert 0.65 < float(w[0]) < 0.75  # three steps of about lr each from 1.0
