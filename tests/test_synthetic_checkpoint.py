"""The shipped reference checkpoint `data_samples/checkpoints/synthetic_lite.pt` (issue "a reference model") on
synthetic streets it never saw: the numbers of `data_samples/checkpoints/README.md`'s "CI subset" row, to 1e-3.

The row is `scripts/eval_reference.py`'s `ci` set: the first 2 streets of seed 11 (20 frames at 208x64, 36
snippets), scored by `train.validation.validate` with the checkpoint's own loss options; the boxes carry the
§4.1 random margin drawn from the checkpoint's `train.seed`. The script is loaded from its file, so the test
scores with the very code that wrote the README.
"""

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT = REPO / "data_samples" / "checkpoints" / "synthetic_lite.pt"
spec = importlib.util.spec_from_file_location("eval_reference", REPO / "scripts" / "eval_reference.py")
eval_reference = importlib.util.module_from_spec(spec)
spec.loader.exec_module(eval_reference)

# data_samples/checkpoints/README.md, the reference checkpoint's "CI subset" row
README_CI = {
    "abs_rel": 0.1347, "abs_rel_obj": 0.2124, "abs_rel_constant": 0.4673, "abs_rel_obj_constant": 0.5842,
    "motion_epe_ratio": 0.6330, "motion_cosine": 0.7042, "motion_iou": 0.4964, "motion_iou_box": 0.6108,
    "motion_iou_otsu": 0.4625,
}


# the same streets with the true depth fed in (`eval_reference.py --oracle depth`), README's "What limits the
# moving-car IoU": the EPE ratio and CSAC's IoU on the true field
README_CI_TRUE_DEPTH = {"motion_epe_ratio": 0.3609, "motion_iou_true": 0.8532}


@pytest.fixture(scope="module")
def ci_streets(tmp_path_factory):
    _, seed, streets, frames = eval_reference.STREET_SETS["ci"]
    return eval_reference.write_streets(tmp_path_factory.mktemp("ci"), seed, streets, frames)


@pytest.fixture(scope="module")
def scores(ci_streets):
    return eval_reference.score(CHECKPOINT, ci_streets)


@pytest.mark.parametrize("key", sorted(README_CI))
def test_the_readmes_numbers(scores, key):
    assert scores[key] == pytest.approx(README_CI[key], abs=1e-3)


def test_it_beats_its_baselines(scores):
    assert scores["abs_rel"] < scores["abs_rel_constant"]
    assert scores["motion_epe_ratio"] < 1.0  # the field is better than no field on the moving cars
    assert scores["motion_iou"] > scores["motion_iou_otsu"]


def test_with_the_true_depth_the_field_and_csac_do_better(scores, ci_streets):
    true_depth = eval_reference.score(CHECKPOINT, ci_streets, oracle=("depth",))
    assert true_depth["abs_rel"] == pytest.approx(0.0, abs=1e-6)  # the depth scored is the ground truth
    for key, want in README_CI_TRUE_DEPTH.items():
        assert true_depth[key] == pytest.approx(want, abs=1e-3)
    assert true_depth["motion_epe_ratio"] < scores["motion_epe_ratio"]
    assert true_depth["motion_iou_true"] > scores["motion_iou_true"] + 0.2
