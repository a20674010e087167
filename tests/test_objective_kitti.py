"""One-batch overfit of phase 1 on the real KITTI frames of `../shared/real/kitti_raw_mini` (issue 17.1).

On these frames the car creeps in traffic: the cars ahead and beside it move with it. Without Monodepth2's
auto-mask, L_p fits those co-moving cars as static scenery (zero forward translation, then a yaw traded against
an opposite sideways translation), after which L_p no longer constrains the depth and L_s / L_g flatten it:
from the synthetic checkpoint the AbsRel against LiDAR rises in 25 steps (0.320 to 0.351, the constant depth's
0.384). With `loss.auto_mask` on (the KITTI config's setting) the same steps sharpen the depth instead (0.304).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from dacsac_lite import fullrun
from dacsac_lite.data import kitti
from dacsac_lite.data.folders import SequenceFolder, collate_snippets
from dacsac_lite.eval import depth as depth_eval
from dacsac_lite.objective import objective
from dacsac_lite.train.phases import apply_phase, get_phase
from dacsac_lite.train.trainer import load_trained_model

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "real" / "kitti_raw_mini"
CHECKPOINT = REPO / "data_samples" / "checkpoints" / "synthetic_lite.pt"
SNIPPETS = (1, 6, 11, 15)  # 4 snippets of 3 frames spread over the 20 frames
STEPS = 25


def _abs_rel(depths: torch.Tensor, gts: list[np.ndarray], constant: bool = False) -> float:
    """Eigen-protocol AbsRel (Garg crop, 1e-3..80 m, median scaling) of depths [B,S,1,H,W] against LiDAR."""
    preds = [np.ones_like(g) if constant else d[0].detach().numpy() for d, g in zip(depths.flatten(0, 1), gts)]
    return depth_eval.evaluate_depth(gts, preds, "kitti_eigen").all["abs_rel"]


def _overfit(batch: dict, gts: list[np.ndarray], cfg, options) -> tuple[float, float]:
    """AbsRel of the synthetic checkpoint's depth before and after STEPS phase-1 steps on `batch` (Adam of `cfg`,
    the loss `options`)."""
    torch.manual_seed(0)
    model, _ = load_trained_model(CHECKPOINT)
    phase = get_phase(1)  # every phase-1 loss at the paper's weight: p 1, g 1, s 0.1, h 0.2
    optimizer = torch.optim.Adam(apply_phase(phase, model), lr=cfg.train.lr, betas=tuple(cfg.train.betas))

    def evaluate() -> float:
        model.eval()
        with torch.no_grad():
            depths = model(batch, residual_enabled=False).depths
        apply_phase(phase, model)
        return _abs_rel(depths, gts)

    start = evaluate()
    for _ in range(STEPS):
        total, _ = objective(model(batch, residual_enabled=False), batch, phase.weights, options)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    return start, evaluate()


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/real/kitti_raw_mini not present")
def test_phase1_overfit_on_real_frames_keeps_the_depth_structure(tmp_path):
    cfg = fullrun.chapter_config("kitti", "fast", progress=False)
    assert cfg.loss.auto_mask, "the KITTI config masks the static / co-moving pixels out of L_p"
    kitti.prepare_kitti_raw(REAL, tmp_path / "prepared", width=208, height=64, progress=False)
    data = SequenceFolder(tmp_path / "prepared", split="train", sequence_length=3, height=64, width=208)
    batch = collate_snippets([data[i] for i in SNIPPETS])
    gts = [g[0].numpy() for g in batch["gt_depth"].flatten(0, 1)]
    constant = _abs_rel(batch["gt_depth"], gts, constant=True)
    start, masked = _overfit(batch, gts, cfg, cfg.loss)
    _, unmasked = _overfit(batch, gts, cfg, dataclasses.replace(cfg.loss, auto_mask=False))
    # measured (session 38): constant 0.384, start 0.320; after 25 steps 0.304 with the auto-mask, 0.351 without
    assert start < constant
    assert masked < start, (start, masked)
    assert unmasked > start, (start, unmasked)
