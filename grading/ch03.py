"""Hidden checks for chapter 03 (networks), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.nets import DAM, ResNetEncoder, count_parameters

LIBRARY = {
    "check_feature_sizes": ["dacsac_lite.nets.resnet.ResNetEncoder.forward"],
    "check_dam_parameters": ["dacsac_lite.nets.resnet.count_parameters", "dacsac_lite.nets.dam.DAM.__init__",
                             "dacsac_lite.nets.dam.ContextBlock.__init__"],
}


def check_feature_sizes(fn: Callable[[int, int], list[tuple[int, int]]]) -> None:
    """Odd and tiny sizes."""
    encoder = ResNetEncoder(3, width_mult=0.25).eval()  # eval: batch norm runs on a 1 x 1 feature too
    for height, width in ((31, 65), (1, 1), (97, 191)):
        with torch.no_grad():
            want = [tuple(f.shape[-2:]) for f in encoder(torch.zeros(1, 3, height, width))]
        got = [tuple(int(s) for s in size) for size in fn(height, width)]
        assert got == want, f"{height} x {width}: expected {want}, got {got}"


def check_dam_parameters(fn: Callable[[int], int]) -> None:
    """Other channel counts."""
    for c in (8, 64, 256):
        want = count_parameters(DAM(c))
        assert int(fn(c)) == want, f"DAM({c}) has {want} parameters, got {int(fn(c))}"
