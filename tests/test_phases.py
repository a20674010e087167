"""The phase table (paper Table 1 + supplement loss weights) and parameter freezing."""

import pytest
import torch

from dacsac_lite.nets import DepthNet, MotionNet
from dacsac_lite.pipeline import DacsacModel
from dacsac_lite.train.phases import (
    PHASES,
    apply_phase,
    get_phase,
    group_modules,
    named_group_parameters,
    phase_table,
)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return DacsacModel(preset="lite")


def test_weights_are_the_supplement_table():
    assert dict(get_phase(1).weights) == {"p": 1.0, "g": 1.0, "s": 0.1, "h": 0.2}
    assert dict(get_phase(2).weights) == {"p": 1.0, "g": 1.0, "s": 0.1, "h": 0.2, "ms": 1.0, "mp": 0.5, "mc": 0.001}
    assert dict(get_phase(3).weights) == {
        "p": 1.0, "g": 1.0, "s": 0.1, "h": 0.2, "mr": 0.2, "ms": 1.0, "mp": 1.0, "mc": 0.001,
    }


def test_table1_trainable_groups_and_residual_switch():
    assert [p.index for p in PHASES] == [1, 2, 3]
    assert get_phase(1).trainable == ("depth", "motion_encoder", "ego_decoder")
    assert get_phase(2).trainable == ("motion_encoder", "ego_decoder", "residual_decoder")
    assert set(get_phase(3).trainable) == {"depth", "motion_encoder", "ego_decoder", "residual_decoder"}
    assert [p.residual_enabled for p in PHASES] == [False, True, True]
    rows = phase_table()
    assert rows[0]["trains"] == "{theta, omega, phi}" and rows[0]["lambda_mr"] == "--"
    assert rows[1]["trains"] == "{omega, phi, psi}" and rows[2]["lambda_mr"] == "0.2"


def test_with_weights_overrides_and_rejects_unknown_keys():
    no_csac = get_phase(3).with_weights({"mr": 0.0})
    assert no_csac.weights["mr"] == 0.0 and no_csac.weights["ms"] == 1.0
    assert get_phase(3).weights["mr"] == 0.2  # the table itself is unchanged
    with pytest.raises(ValueError, match="unknown loss weight"):
        get_phase(1).with_weights({"q": 1.0})
    with pytest.raises(ValueError, match="no phase 4"):
        get_phase(4)


def test_every_parameter_in_exactly_one_group(model):
    groups = {}
    for group, name, _ in named_group_parameters(model):
        groups.setdefault(group, []).append(name)
    assert sum(len(v) for v in groups.values()) == len(list(model.parameters()))
    assert set(groups["depth"]) == {n for n, _ in model.depth_net.named_parameters(prefix="depth_net")} | {"height_prior"}
    assert all(n.startswith("motion_net.residual_decoder.") for n in groups["residual_decoder"])
    assert all(n.startswith("motion_net.ego_decoder.") for n in groups["ego_decoder"])
    assert any(n.startswith("motion_net.dams.") for n in groups["motion_encoder"])


def test_non_shared_encoder_goes_to_omega():
    model = DacsacModel(DepthNet(preset="lite"), MotionNet(preset="lite", shared_encoder=False))
    names = [n for g, n, _ in named_group_parameters(model) if g == "motion_encoder"]
    assert any(n.startswith("motion_net.res_encoder.") for n in names)


def test_apply_phase_freezes_and_sets_modes(model):
    depth, motion = model.depth_net, model.motion_net
    trainable = apply_phase(get_phase(2), model)
    assert not any(p.requires_grad for p in depth.parameters()) and not model.height_prior.requires_grad
    assert all(p.requires_grad for p in motion.parameters())
    assert {id(p) for p in trainable} == {id(p) for p in motion.parameters()}
    assert not depth.training and motion.training
    apply_phase(get_phase(1), model)
    assert all(p.requires_grad for p in depth.parameters()) and depth.training and model.height_prior.requires_grad
    assert not any(p.requires_grad for p in motion.residual_decoder.parameters())
    assert not motion.residual_decoder.training and motion.encoder.training
    assert list(group_modules(model)) == ["depth", "motion_encoder", "ego_decoder", "residual_decoder"]


def test_without_drops_groups_from_the_trained_set(model):
    depth_only = get_phase(3).without(["motion_encoder", "ego_decoder"])
    assert depth_only.trainable == ("depth", "residual_decoder") and depth_only.weights == get_phase(3).weights
    trainable = apply_phase(depth_only, model)
    assert not any(p.requires_grad for p in model.motion_net.encoder.parameters()) and not model.motion_net.encoder.training
    assert {id(p) for p in trainable} == {id(p) for p in [*model.depth_net.parameters(), model.height_prior,
                                                          *model.motion_net.residual_decoder.parameters()]}
    with pytest.raises(ValueError, match="unknown parameter groups"):
        get_phase(1).without(["decoder"])

