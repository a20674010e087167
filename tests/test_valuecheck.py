"""The value-check switch (issue 20): on at the public API, off inside the library's own calls, on everywhere in debug."""

import pytest
import torch

from dacsac_lite import valuecheck
from dacsac_lite.geometry import inverse_warp
from dacsac_lite.train.runlog import read_log
from dacsac_lite.train.trainer import Trainer


@pytest.fixture
def no_debug():
    """The library's default (the test suite runs in debug mode)."""
    previous = valuecheck.set_debug(False)
    yield
    valuecheck.set_debug(previous)


def _nan_warp():
    K = torch.tensor([[10.0, 0.0, 5.5], [0.0, 10.0, 3.5], [0.0, 0.0, 1.0]])[None]
    image = torch.full((1, 3, 8, 12), float("nan"))
    return inverse_warp(image, torch.ones(1, 1, 8, 12), torch.eye(4)[None], K)


def test_internal_calls_skip_value_checks_but_not_shape_checks(no_debug):
    assert valuecheck.check_values()
    with pytest.raises(ValueError, match="src_image contains NaN or inf"):
        _nan_warp()  # a call from outside: checked
    with valuecheck.internal():
        assert not valuecheck.check_values()
        with valuecheck.internal():  # nested
            assert not valuecheck.check_values()
        assert not valuecheck.check_values()
        assert torch.isnan(_nan_warp().image).all()  # no check, the NaN goes through
        with pytest.raises(ValueError, match="tgt_depth must have shape"):
            inverse_warp(torch.rand(1, 3, 8, 12), torch.ones(1, 2, 8, 12), torch.eye(4)[None], torch.eye(3)[None])
    assert valuecheck.check_values()


def test_debug_mode_checks_values_inside():
    previous = valuecheck.set_debug(True)
    try:
        with valuecheck.internal(), pytest.raises(ValueError, match="NaN or inf"):
            _nan_warp()
    finally:
        valuecheck.set_debug(previous)


@pytest.mark.parametrize("phase", [1, 3])
def test_training_step_without_value_checks_still_skips_a_nan_forward(tmp_path, no_debug, phase):
    """NaN weights: without the checks inside the step the NaN reaches the loss, and the trainer skips the step.

    (In phase 3 CSAC, which synchronises anyway for its set sizes, keeps its own check and names the input.)
    """
    from dacsac_lite.data.synthetic import write_dataset
    from dacsac_lite.train.config import load_config

    root = tmp_path / "data"
    write_dataset(root, num_sequences=1, num_frames=3, height=40, width=64, seed=0, progress=False)
    cfg = load_config(None, [
        f"data.root={root}", "data.height=40", "data.width=64", "data.snippet_length=3", "data.val_split=none",
        "model.preset=lite", "train.batch_size=1", "train.samples_per_epoch=1", "train.progress=false",
        f"train.phases=[{phase}]", "train.epochs=[1, 1, 1]", f"train.out_dir={tmp_path / 'run'}",
    ])
    tr = Trainer(cfg)
    with torch.no_grad():
        next(tr.model.depth_net.parameters()).fill_(float("nan"))
    before = {k: v.clone() for k, v in tr.model.state_dict().items()}
    tr.fit()
    records = read_log(tmp_path / "run" / "log.jsonl")
    assert [r["kind"] for r in records] == ["skip"]
    assert records[0]["reason"].startswith("non-finite loss" if phase == 1 else "non-finite")
    after = tr.model.state_dict()
    assert all(torch.equal(v, before[k]) or torch.isnan(v).any() for k, v in after.items())
