"""Validation metrics on the synthetic world: exact for the ground truth, and the constant-depth baseline by hand."""

import math

import numpy as np
import pytest
import torch

from dacsac_lite.data.boxes import boxes_to_mask
from dacsac_lite.data.folders import SequenceFolder
from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.pipeline import DacsacModel, gt_residual_overrides
from dacsac_lite.train.validation import evenly_spaced_batches, segmentation_pair, validate


class TruthModel(torch.nn.Module):
    """The pipeline fed with the true depth, poses and residual motion of the pairs (2, 1) and (1, 0)."""

    def __init__(self):
        super().__init__()
        self.model = DacsacModel(preset="lite")

    def forward(self, batch, residual_enabled=True, overrides=None):
        overrides = {"depth": batch["gt_depth"], "pose": batch["gt_pose"]}
        if residual_enabled:
            overrides["residual"] = gt_residual_overrides(batch["gt_residual"])
        return self.model(batch, residual_enabled=residual_enabled, overrides=overrides, pairs=[(2, 1), (1, 0)])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    write_dataset(root, num_sequences=1, num_frames=4, height=48, width=96, seed=2, progress=False)
    return SequenceFolder(root, split="train", sequence_length=3)


def test_ground_truth_scores_perfectly_and_constant_depth_by_hand(dataset):
    metrics = validate(TruthModel(), evenly_spaced_batches(dataset, 0, 2))
    assert metrics["abs_rel"] < 1e-6 and metrics["abs_rel_obj"] < 1e-6 and metrics["a1"] == 1.0
    want, want_obj = [], []
    for i in range(len(dataset)):
        gt = dataset[i]["gt_depth"][1, 0].numpy().astype(np.float64)
        seen = (gt > 1e-3) & (gt < 80)
        car = seen & (dataset[i]["gt_instance"][1, 0].numpy() > 0)
        scale = np.median(gt[seen])  # constant depth, median-scaled over the whole image: median(gt) everywhere
        want.append(np.mean(np.abs(scale - gt[seen]) / gt[seen]))
        want_obj.append(np.mean(np.abs(scale - gt[car]) / gt[car]))
    assert metrics["abs_rel_constant"] == pytest.approx(np.mean(want), rel=1e-6)
    assert metrics["abs_rel_obj_constant"] == pytest.approx(np.mean(want_obj), rel=1e-6)
    assert metrics["motion_iou"] > 0.6  # CSAC on the true residual finds the moving cars
    assert metrics["photometric"] < 0.3  # L_p of the truth: only the resampling floor (a random model: ~0.9)


def test_phase1_has_no_motion_iou_and_the_segmentation_pair(dataset):
    metrics = validate(TruthModel(), evenly_spaced_batches(dataset, 1, 1), residual_enabled=False)
    assert "motion_iou" not in metrics and math.isfinite(metrics["abs_rel"])
    assert segmentation_pair(3) == (2, 1) and segmentation_pair(2) == (0, 1)
    assert len(list(evenly_spaced_batches(dataset, 1, 1))) == 1 and len(dataset) == 2


class ZeroFieldModel(TruthModel):
    """True depth and poses, residual field exactly zero."""

    def forward(self, batch, residual_enabled=True, overrides=None):
        overrides = {"depth": batch["gt_depth"], "pose": batch["gt_pose"]}
        zero = {k: torch.zeros_like(v) for k, v in gt_residual_overrides(batch["gt_residual"]).items()}
        return self.model(batch, residual_enabled=True, overrides={**overrides, "residual": zero}, pairs=[(2, 1), (1, 0)])


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """Moving cars at the lite size, the boxes with the paper's random margin (seeded)."""
    root = tmp_path_factory.mktemp("street")
    write_dataset(root, num_sequences=1, num_frames=4, height=64, width=208, seed=5, progress=False)
    return SequenceFolder(root, split="train", sequence_length=3, box_margin=0.1)


def test_motion_metrics_of_the_true_and_of_a_zero_field(street):
    true = validate(TruthModel(), evenly_spaced_batches(street, 0, 2))
    zero = validate(ZeroFieldModel(), evenly_spaced_batches(street, 0, 2))
    assert true["motion_epe"] == 0.0 and true["motion_epe_ratio"] == 0.0 and true["motion_cosine"] == pytest.approx(1.0)
    assert true["motion_iou"] >= 0.9 and true["motion_iou"] == true["motion_iou_true"]
    assert zero["motion_iou"] == 0.0 and zero["motion_epe_ratio"] == 1.0  # every box shows no motion
    assert zero["motion_epe"] == pytest.approx(true["motion_epe_zero"])
    for key in ("motion_iou_box", "motion_iou_otsu", "motion_iou_true"):  # the baselines do not depend on the field
        assert zero[key] == pytest.approx(true[key])
    assert true["motion_iou"] > true["motion_iou_box"] and true["motion_iou"] > true["motion_iou_otsu"]
    assert true["motion_static_ratio"] == 0.0 and zero["motion_static_ratio"] == 0.0


class BoxFillingModel(TruthModel):
    """True depth and poses; every pixel of a box (road, background, other cars) moves by 0.5 m along z."""

    def forward(self, batch, residual_enabled=True, overrides=None):
        overrides = {"depth": batch["gt_depth"], "pose": batch["gt_pose"]}
        H, W = batch["images"].shape[-2:]
        field = {}
        for a, b in [(2, 1), (1, 0)]:
            inside = boxes_to_mask([boxes[b] for boxes in batch["boxes"]], H, W).float()  # [B,1,H,W]
            field[(a, b)] = torch.cat([torch.zeros_like(inside), torch.zeros_like(inside), 0.5 * inside], dim=1)
        return self.model(batch, residual_enabled=True, overrides={**overrides, "residual": field}, pairs=[(2, 1), (1, 0)])


def test_the_static_ratio_sees_a_field_that_fills_the_boxes(street):
    metrics = validate(BoxFillingModel(), evenly_spaced_batches(street, 0, 2))
    speed = metrics["motion_epe_zero"]  # the mean true motion of the moving pixels
    assert metrics["motion_static_ratio"] == pytest.approx(0.5 / speed, rel=1e-5)  # |T_res| = 0.5 on every static box pixel
    assert metrics["motion_iou"] == pytest.approx(metrics["motion_iou_box"], abs=1e-6)  # the IoU sees only the box
