"""Training configs: YAML files, dotted overrides, type checks, fingerprints."""

from pathlib import Path

import pytest

from dacsac_lite.train.config import (
    Config,
    config_differences,
    load_config,
    model_fingerprint,
    run_fingerprint,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_defaults_are_the_paper_settings():
    t = Config().train
    assert (t.lr, t.betas, t.batch_size, t.samples_per_epoch, t.epochs) == (1e-4, [0.9, 0.999], 4, 1000, [10, 10, 10])
    assert Config().data.box_margin == 0.1


@pytest.mark.parametrize("name,size", [("kitti", (256, 832)), ("cityscapes", (256, 832)), ("waymo", (320, 480))])
def test_dataset_configs_use_the_paper_resolution(name, size):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    assert (cfg.data.height, cfg.data.width) == size
    assert cfg.model.preset == "paper" and cfg.train.lr == 1e-4 and cfg.train.batch_size == 4


def test_synthetic_preset_is_lite():
    cfg = load_config(CONFIGS / "synthetic.yaml")
    assert cfg.model.preset == "lite" and cfg.data.height * cfg.data.width <= 128 * 416


def test_overrides_parse_yaml_and_floats_written_as_1e_4(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("train:\n  lr: 1e-4\n")  # YAML 1.1 reads this as a string
    cfg = load_config(path, ["train.phases=[2, 3]", "train.progress=false", "loss.weights.phase3.mr=0"])
    assert cfg.train.lr == 1e-4 and isinstance(cfg.train.lr, float)
    assert cfg.train.phases == [2, 3] and cfg.train.progress is False
    assert cfg.loss.weights == {"phase3": {"mr": 0.0}}


@pytest.mark.parametrize(
    "override,message",
    [
        (["train.lrr=1"], "unknown key"),
        (["optim.lr=1"], "unknown config section"),
        (["train.batch_size=two"], "must be of type int"),
        (["train.progress=1"], "must be of type bool"),
        (["train.phases=[3, 1]"], "increasing"),
        (["train.epochs=[1, 1]"], "3 non-negative"),
        (["loss.weights.phase4.p=1"], "unknown phases"),
        (["model.dam_position=first"], "dam_position"),
        (["lr=1"], "section.key=value"),
        (["loss.ssim_window=4"], "odd int"),
        (["loss.photometric_blur=[0]"], "positive standard deviations"),
        (["loss.motion_normalization=depth"], "motion_normalization"),
        (["loss.gammas=[1]"], "two finite numbers"),
        (["loss.csac_hypotheses=0"], "csac_hypotheses"),
        (["model.splat_upscale=0"], "splat_upscale"),
        (["train.oracle=[flow]"], "train.oracle"),
        # finding 6 of issue 18: these used to pass (or die later with a ZeroDivisionError)
        (["train.lr=.inf"], "finite numbers; NaN or inf in train.lr"),
        (["train.lr=nan"], "NaN or inf in train.lr"),
        (["train.grad_clip=.nan"], "NaN or inf in train.grad_clip"),
        (["loss.weights.phase1.p=.nan"], "NaN or inf in loss.weights.phase1.p"),
        (["train.batch_size=true"], "train.batch_size must be of type int, got True"),
        (["train.log_every=0"], "train.log_every must be an integer >= 1"),
        (["train.checkpoint_every=-1"], "train.checkpoint_every must be an integer >= 0"),
        (["train.lr=[1"], "not valid YAML"),
    ],
)
def test_bad_settings_raise(override, message):
    with pytest.raises(ValueError, match=message):
        load_config(None, override)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_config(tmp_path / "nope.yaml")


def test_fingerprints_separate_architecture_from_runtime():
    base = load_config(None)
    runtime = load_config(None, ["train.progress=false", "train.out_dir=elsewhere", "train.val_every=7"])
    lr = load_config(None, ["train.lr=3e-4"])
    arch = load_config(None, ["model.dam_position=none"])
    assert run_fingerprint(base) == run_fingerprint(runtime)
    assert run_fingerprint(base) != run_fingerprint(lr) and model_fingerprint(base) == model_fingerprint(lr)
    assert model_fingerprint(base) != model_fingerprint(arch)
    from dacsac_lite.train.config import to_dict

    assert config_differences(to_dict(base), lr) == ["train.lr: 0.0001 -> 0.0003"]


def test_every_loss_and_model_option_is_reachable_and_fingerprinted():
    base = load_config(None)
    changed = load_config(None, [
        "loss.gammas=[1, 0]", "loss.photometric_blur=[2, 4]", "loss.motion_normalization=translation",
        "loss.csac_relative_floor=0.1", "loss.csac_hypotheses=null", "loss.auto_mask=true", "loss.tau=0.5",
        "model.splat_upscale=1", "model.height_prior=1.6", "train.oracle=[depth, pose]", "model.rigid_boxes=true",
        "model.box_search=true", "model.search_mask=true", "model.box_owner=depth", "model.search_weight=3",
        "model.search_margin=0.01", "loss.height_depth=foreground", "loss.min_reprojection=true",
        "data.scale_range=[1.0, 1.0]",
    ])
    assert changed.loss.gammas == [1.0, 0.0] and changed.loss.photometric_blur == [2.0, 4.0]
    assert changed.loss.min_reprojection is True and changed.data.scale_range == [1.0, 1.0]
    assert changed.loss.csac_hypotheses is None and changed.model.splat_upscale == 1
    assert changed.train.oracle == ["depth", "pose"]
    assert run_fingerprint(base) != run_fingerprint(changed)
    assert model_fingerprint(base) == model_fingerprint(changed)  # none of them changes the weights a model has
    from dacsac_lite.train.trainer import build_model

    model = build_model(changed)
    assert model.splat_upscale == 1 and float(model.height_prior) == pytest.approx(1.6) and model.rigid_boxes
    assert model.box_search and model.search_mask and model.box_owner == "depth"
    assert (model.search_weight, model.search_margin) == (3.0, 0.01) and changed.loss.height_depth == "foreground"
    for sets in (["model.box_search=true"], ["model.rigid_boxes=true", "model.search_mask=true"],
                 ["model.box_owner=depth"], ["model.rigid_boxes=true", "model.search_weight=3"]):
        with pytest.raises(ValueError, match="rigid_boxes=False|box_search=False"):
            load_config(None, sets)
    with pytest.raises(ValueError, match="box_owner must be one of"):
        load_config(None, ["model.rigid_boxes=true", "model.box_owner=nearest"])
    with pytest.raises(ValueError, match="model.search_weight must be a finite number"):
        load_config(None, ["model.rigid_boxes=true", "model.box_search=true", "model.search_weight=-1"])


def test_errors_name_the_file_or_the_override(tmp_path):
    """Finding 6 of issue 18: YAML errors named `"<unicode string>"`, not the file."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  lr: 1e-4\n  phases: [1, 2\n")
    with pytest.raises(ValueError, match=f"config file {bad} is not valid YAML: .* line 4") as err:
        load_config(bad)
    assert "<unicode string>" not in str(err.value)
    bad.write_text("train:\n  log_every: 0\n")
    with pytest.raises(ValueError, match=f"^config file {bad}: train.log_every"):
        load_config(bad, ["train.lr=1e-3"])
    bad.write_text("train:\n  lr: 1.0e-3\n")
    with pytest.raises(ValueError, match="^--set train.lr=.inf: .*train.lr"):
        load_config(bad, ["train.lr=.inf"])


# The config and fingerprints stored in the first shipped synthetic_lite.pt (git history), saved before
# `model.refine_channels` and the box options existed.
OLD_CHECKPOINT = {
    "config": {
        "data": {"root": "out/pretrain_data", "train_split": "train", "val_split": "val", "height": 64, "width": 208,
                 "snippet_length": 3, "augment": True, "box_margin": 0.1, "num_workers": 0},
        "model": {"preset": "lite", "dam_position": "last", "shared_encoder": True, "imagenet_weights": None,
                  "inverse_consistent_ego": True},
        "loss": {"weights": {}},
        "train": {"phases": [1, 2, 3], "epochs": [10, 4, 4], "samples_per_epoch": 200, "batch_size": 4, "lr": 0.0005,
                  "betas": [0.9, 0.999], "grad_clip": 0.0, "seed": 0, "device": "auto", "num_threads": 1, "bf16": False,
                  "out_dir": "runs/pretrained", "val_every": 0, "val_snippets": 16, "checkpoint_every": 0, "log_every": 1,
                  "progress": False},
    },
    "model_fingerprint": "cd63187d3e2a7a0d",
    "run_fingerprint": "d76dd6acb04b1eae",
}


def test_a_field_added_later_keeps_old_checkpoints_loadable():
    """A checkpoint saved before `model.refine_channels` existed keeps its fingerprint at the field's old value."""
    from dacsac_lite.train.config import from_dict

    ckpt = OLD_CHECKPOINT
    cfg = from_dict(ckpt["config"])
    assert cfg.model.refine_channels == 4
    assert model_fingerprint(cfg) == model_fingerprint(ckpt["config"]) == ckpt["model_fingerprint"]
    assert run_fingerprint(cfg) == run_fingerprint(ckpt["config"]) == ckpt["run_fingerprint"]
    assert config_differences(ckpt["config"], cfg) == []
    wide = from_dict({**ckpt["config"], "model": {**ckpt["config"]["model"], "refine_channels": 32}})
    assert model_fingerprint(wide) != model_fingerprint(ckpt["config"])
    assert config_differences(ckpt["config"], wide) == ["model.refine_channels: 4 -> 32"]
