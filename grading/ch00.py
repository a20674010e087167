"""Hidden checks for chapter 00 (the synthetic world), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.geometry import invert_pose

LIBRARY = {
    "check_box_from_mask": ["dacsac_lite.data.boxes.boxes_from_instance_mask", "dacsac_lite.data.synthetic._boxes_from_mask"],
    "check_flow": ["dacsac_lite.geometry.backproject", "dacsac_lite.geometry.project", "dacsac_lite.geometry.inverse_warp"],
}


def check_box_from_mask(fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
    """Masks touching the image border, and cars of another synthetic frame."""
    mask = torch.zeros(6, 9, dtype=torch.bool)
    mask[3:, 7:] = True
    assert fn(mask).tolist() == [7, 3, 9, 6], "a mask touching the bottom-right corner: x2 = W and y2 = H"
    seq = render_sequence(1, 40, 120, seed=7)
    for i, expected in zip(seq.box_ids[0].tolist(), seq.boxes[0]):
        assert torch.equal(fn(seq.instance_masks[0, 0] == i).float(), expected), f"car {i} of another frame: wrong box"


def check_flow(fn: Callable[..., torch.Tensor]) -> None:
    """Another synthetic sequence, batch of three, against its ground-truth flow."""
    seq = render_sequence(4, 40, 128, seed=11)
    T = invert_pose(seq.cam_to_world[1:]) @ seq.cam_to_world[:-1]
    flow = fn(seq.depth[:-1], seq.K.expand(3, 3, 3), T, seq.residual)
    ok = seq.flow_valid.expand(-1, 2, -1, -1)
    err = (flow - seq.flow)[ok].abs().max().item()
    assert err < 0.05, f"another synthetic sequence: the flow is off by up to {err:.3f} px"
