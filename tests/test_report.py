"""`train.report.plot_report`: one column per model beside the ground truth."""

import pytest
import torch

from dacsac_lite.train.report import SnippetPrediction, plot_report


def _prediction(iou: float) -> SnippetPrediction:
    g = torch.Generator().manual_seed(0)
    H, W = 8, 12
    moving = torch.zeros(1, H, W, dtype=torch.bool)
    moving[:, 2:5, 3:7] = True
    return SnippetPrediction(
        target_image=torch.rand(3, H, W, generator=g), source_image=torch.rand(3, H, W, generator=g),
        boxes=torch.tensor([[3.0, 2.0, 6.0, 4.0]]), depth=1 + torch.rand(1, H, W, generator=g),
        gt_depth=1 + torch.rand(1, H, W, generator=g), residual=torch.rand(3, H, W, generator=g),
        gt_residual=torch.rand(3, H, W, generator=g), inliers=moving.float(), segmentation=moving,
        gt_moving=moving, motion_iou=iou,
    )


def _titles(fig) -> list[str]:
    return [a.get_title() for a in fig.axes]


def test_one_model_beside_the_ground_truth(tmp_path):
    fig = plot_report(_prediction(0.5), "one", tmp_path / "one.png")
    titles = _titles(fig)
    assert "predicted depth (median-scaled)" in titles and "ground-truth depth" in titles
    assert "predicted: CSAC inliers (segmentation IoU 0.50)" in titles
    assert (tmp_path / "one.png").stat().st_size > 10_000


def test_two_models_get_a_column_each():
    fig = plot_report({"demo": _prediction(0.25), "reference": _prediction(0.75)})
    titles = _titles(fig)
    assert fig.axes[0].get_subplotspec().get_gridspec().get_geometry() == (4, 3)
    for name, iou in (("demo", "0.25"), ("reference", "0.75")):
        assert f"{name} depth (median-scaled)" in titles and f"{name} residual motion" in titles
        assert f"{name}: CSAC inliers (segmentation IoU {iou})" in titles
    assert titles.count("ground-truth depth") == 1 and "moving cars (ground truth)" in titles


def test_no_prediction_is_refused():
    with pytest.raises(ValueError, match="at least one prediction"):
        plot_report({})
