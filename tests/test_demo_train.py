"""`dacsac-lite demo` trains the three phases: metrics.json, report.png and checkpoint.pt, and it learns.

Tiny settings (40x64, the 3 snippets of one training sequence, 60 phase-1 steps, 1 step each of phases 2
and 3), evaluated on the training sequence itself (`data.val_split=train`): this checks the demo's
plumbing and that a short run learns, not generalisation; the full demo evaluates on held-out sequences.
Measured here: photometric 0.877 -> 0.495 and AbsRel 0.702 -> 0.614 after phase 1 (constant depth 0.706).
"""

import json
import math

import pytest
import torch

from dacsac_lite import cli
from dacsac_lite.data import format as fmt
from dacsac_lite.demo import (DEMO_CONFIG, RECIPE_CONFIG, REFERENCE_CHECKPOINT, load_reference, recipe_overrides,
                               train_demo)
from dacsac_lite.train.checkpoint import load_checkpoint, save_checkpoint
from dacsac_lite.train.config import load_config
from dacsac_lite.train.trainer import build_model
from dacsac_lite.train.runlog import read_log

TINY = [
    "data.height=40", "data.width=64", "data.augment=false", "data.box_margin=0", "data.val_split=train",
    "train.batch_size=3", "train.samples_per_epoch=3", "train.epochs=[60,1,1]", "train.lr=1e-3",
    "train.val_every=60", "train.num_threads=1",
]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    threads = torch.get_num_threads()
    torch.manual_seed(0)
    cfg = load_config(DEMO_CONFIG, TINY)
    reference = save_checkpoint(tmp_path_factory.mktemp("ref") / "reference.pt", cfg, build_model(cfg))  # untrained
    train_demo(out, seed=0, progress=False, sequences=2, frames=5, overrides=TINY, reference=reference)
    torch.set_num_threads(threads)
    return out


def test_demo_command_passes_the_training_options(tmp_path):
    args = cli.build_parser().parse_args(
        ["demo", "--out", str(tmp_path), "--train-sequences", "3", "--train-frames", "7", "--set", "train.lr=1e-3"]
    )
    assert (args.train_sequences, args.train_frames, args.set, args.no_train) == (3, 7, ["train.lr=1e-3"], False)
    assert not args.paper and cli.build_parser().parse_args(["demo", "--out", str(tmp_path), "--paper"]).paper


def test_the_recipe_is_the_reference_configs_model_and_objective():
    demo, reference = load_config(DEMO_CONFIG, recipe_overrides()), load_config(RECIPE_CONFIG)
    assert demo.model == reference.model and demo.loss == reference.loss
    assert demo.train == load_config(DEMO_CONFIG).train and demo.data == load_config(DEMO_CONFIG).data
    paper = load_config(DEMO_CONFIG)
    assert not paper.model.rigid_boxes and paper.loss.weights == {} and demo.loss.weights["phase2"] == {"mp": 0.17, "g": 30}


def test_metrics_are_finite_and_beat_a_constant_depth(demo):
    metrics = json.loads((demo / "metrics.json").read_text())
    for key in ("abs_rel", "abs_rel_obj", "abs_rel_constant", "motion_iou", "a1", "photometric"):
        assert math.isfinite(metrics[key]), key
    assert metrics["abs_rel"] < metrics["abs_rel_constant"]
    assert 0.0 <= metrics["motion_iou"] <= 1.0 and metrics["steps"] == 62
    for key in ("motion_epe", "motion_epe_zero", "motion_epe_ratio", "motion_cosine", "motion_iou_box",
                "motion_iou_otsu", "motion_iou_true", "motion_static_ratio"):
        assert key in metrics, key
    assert metrics["motion_epe_zero"] > 0 and metrics["motion_epe_ratio"] > 0  # moving cars are in view
    # the recipe's boxes move as one: the CSAC inliers beat the Otsu foreground even here (measured 0.746 vs 0.371;
    # the EPE ratio, 1.10 at this size, needs the full demo: 0.684 there, README)
    assert metrics["motion_iou"] > metrics["motion_iou_otsu"]


def test_short_run_lowers_photometric_loss_and_abs_rel(demo):
    val = [r for r in read_log(demo / "train" / "log.jsonl") if r["kind"] == "val"]
    start, phase1 = val[0], next(r for r in val if r["global_step"] == 60)
    print({k: (round(start[k], 3), round(phase1[k], 3)) for k in ("photometric", "abs_rel", "abs_rel_constant")})
    assert phase1["photometric"] < 0.9 * start["photometric"]
    assert phase1["abs_rel"] < start["abs_rel"] - 0.05
    assert [r["global_step"] for r in val] == [0, 60]


def test_report_checkpoint_and_pictures(demo):
    image = fmt.read_image(demo / "report.png")
    assert image.shape[0] > 600 and image.shape[1] > 800 and image.std() > 0.05
    ckpt = load_checkpoint(demo / "checkpoint.pt")
    assert "progress" not in ckpt and ckpt["config"]["model"]["preset"] == "lite"
    assert ckpt["config"]["model"]["rigid_boxes"] and ckpt["config"]["model"]["box_search"]  # the recipe by default
    assert (demo / "train" / "phase3.pt").is_file()


def test_the_reference_is_scored_on_the_same_snippets_and_drawn_beside(demo):
    metrics = json.loads((demo / "metrics.json").read_text())
    ref = metrics["reference"]
    assert ref["checkpoint"].endswith("reference.pt")
    assert ref["abs_rel_constant"] == metrics["abs_rel_constant"]  # the same snippets, the same ground truth
    assert ref["motion_iou_box"] == metrics["motion_iou_box"] and ref["abs_rel"] != metrics["abs_rel"]
    assert fmt.read_image(demo / "report.png").shape[1] > 1500  # three columns: demo, reference, ground truth


@pytest.mark.skipif(not REFERENCE_CHECKPOINT.is_file(), reason="no shipped reference checkpoint")
def test_a_reference_of_another_size_is_not_shown(capsys):
    assert load_reference(REFERENCE_CHECKPOINT, load_config(DEMO_CONFIG, TINY)) is None
    assert "not shown" in capsys.readouterr().out
    assert load_reference(None, load_config(DEMO_CONFIG, TINY)) is None
