"""Hidden checks for chapter 07 (training), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

import copy
from typing import Callable

import numpy as np

from dacsac_lite.nets import DepthNet, MotionNet
from dacsac_lite.pipeline import DacsacModel
from dacsac_lite.train.phases import PHASES, apply_phase
from dacsac_lite.train.sampler import EpochBatchSampler

LIBRARY = {
    "check_frozen_names": ["dacsac_lite.train.phases.apply_phase", "dacsac_lite.train.phases.set_train_modes"],
    "check_epoch_indices": ["dacsac_lite.train.sampler.EpochBatchSampler.epoch_indices",
                            "dacsac_lite.train.sampler.EpochBatchSampler.__iter__"],
}


def check_frozen_names(fn: Callable[[DacsacModel, int], set]) -> None:
    """The phases in reverse order, on a model whose parameters were all frozen beforehand (Table 1, not the state)."""
    model = DacsacModel(DepthNet(preset="lite"), MotionNet(preset="lite", shared_encoder=False))
    for phase in reversed(PHASES):
        reference = copy.deepcopy(model)
        apply_phase(phase, reference)
        want = {n for n, p in reference.named_parameters() if not p.requires_grad}
        model.requires_grad_(False)
        assert set(fn(model, phase.index)) == want, f"phase {phase.index}: wrong frozen names (from Table 1, not requires_grad)"


def check_epoch_indices(fn: Callable[[int, int, int, int], np.ndarray]) -> None:
    """Other sizes, seeds and epochs, a sample count of many datasets."""
    for size, samples, seed, epoch in ((3, 11, 5, 0), (13, 13, 9, 4), (1, 3, 2, 2), (20, 7, 0, 30)):
        want = EpochBatchSampler(size, samples, batch_size=1, seed=seed).epoch_indices(epoch)
        got = np.asarray(fn(size, samples, seed, epoch))
        assert got.shape == want.shape and (got == want).all(), f"({size}, {samples}, {seed}, {epoch}): wrong indices"
