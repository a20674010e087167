"""The multi-phase training scheme as data: paper Table 1 and the supplement's loss-weight table.

| phase | tasks                   | trains (parameters)   | losses            |
|-------|-------------------------|-----------------------|-------------------|
| 1     | depth, ego-motion       | theta, omega, phi     | L^{p1}            |
| 2     | ego-motion, residual    | omega, phi, psi       | L^{p1} + L^{p2}   |
| 3     | depth, ego, residual    | theta, omega, phi, psi| L^{p1} + L^{p2}   |

theta = DepthNet, omega = the shared motion encoder (with DAM), phi = the ego-motion decoder,
psi = the residual-motion-field decoder (the group names below are those of `DacsacModel`'s
modules). In phase 1 the residual branch is switched off (the
residual motion is zero, §3.4), so psi is neither run nor trained. Loss weight keys are the
subscripts of Eq. 6 (`p, g, s, h` of L^{p1}; `mr, ms, mp, mc` of L^{p2}), the keys of
`dacsac_lite.objective.objective`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import torch.nn as nn

from dacsac_lite.objective import LOSS_KEYS

GROUP_SYMBOLS: Mapping[str, str] = MappingProxyType(
    {"depth": "theta", "motion_encoder": "omega", "ego_decoder": "phi", "residual_decoder": "psi"}
)


@dataclass(frozen=True)
class Phase:
    """One row of Table 1: what runs, what trains, and the weight of every loss term."""

    index: int
    tasks: tuple[str, ...]
    trainable: tuple[str, ...]
    residual_enabled: bool
    weights: Mapping[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """`phase1`, `phase2`, `phase3` (the key used in configs and logs)."""
        return f"phase{self.index}"

    def with_weights(self, overrides: Mapping[str, float]) -> Phase:
        """A copy with some loss weights replaced (e.g. `{"mr": 0.0}` switches CSAC off)."""
        unknown = set(overrides) - set(LOSS_KEYS)
        if unknown:
            raise ValueError(f"unknown loss weight keys {sorted(unknown)} for {self.name}; keys are {LOSS_KEYS}")
        return Phase(self.index, self.tasks, self.trainable, self.residual_enabled, {**self.weights, **overrides})

    def without(self, frozen: Iterable[str]) -> Phase:
        """A copy that leaves the groups in `frozen` untrained (`train.freeze`: fine-tune some networks only)."""
        frozen = set(frozen)
        unknown = frozen - set(GROUP_SYMBOLS)
        if unknown:
            raise ValueError(f"unknown parameter groups {sorted(unknown)}; groups are {list(GROUP_SYMBOLS)}")
        trainable = tuple(g for g in self.trainable if g not in frozen)
        return Phase(self.index, self.tasks, trainable, self.residual_enabled, self.weights)


_P1 = {"p": 1.0, "g": 1.0, "s": 0.1, "h": 0.2}

PHASES: tuple[Phase, ...] = (
    Phase(1, ("depth", "ego"), ("depth", "motion_encoder", "ego_decoder"), False, MappingProxyType(dict(_P1))),
    Phase(
        2,
        ("ego", "res"),
        ("motion_encoder", "ego_decoder", "residual_decoder"),
        True,
        MappingProxyType({**_P1, "ms": 1.0, "mp": 0.5, "mc": 0.001}),
    ),
    Phase(
        3,
        ("depth", "ego", "res"),
        ("depth", "motion_encoder", "ego_decoder", "residual_decoder"),
        True,
        MappingProxyType({**_P1, "mr": 0.2, "ms": 1.0, "mp": 1.0, "mc": 0.001}),
    ),
)


def get_phase(index: int) -> Phase:
    """The phase with number `index` (1, 2 or 3)."""
    for phase in PHASES:
        if phase.index == index:
            return phase
    raise ValueError(f"no phase {index}; the scheme has phases {[p.index for p in PHASES]}")


def group_modules(model: nn.Module) -> dict[str, nn.Module]:
    """The modules of the four parameter groups of a `DacsacModel`: theta, omega (encoder(s) + DAM), phi, psi."""
    motion = model.motion_net
    encoders = [m for m in (motion.encoder, motion.res_encoder, motion.dams) if m is not None]
    return {
        "depth": model.depth_net,
        "motion_encoder": nn.ModuleList(encoders),
        "ego_decoder": motion.ego_decoder,
        "residual_decoder": motion.residual_decoder,
    }


def named_group_parameters(model: nn.Module) -> Iterator[tuple[str, str, nn.Parameter]]:
    """Yield `(group, name, parameter)` for every parameter of a `DacsacModel`; raises if one has no group.

    The learnable object height prior of L_h (`height_prior`) trains with DepthNet (theta): it sets the
    scale of the depth through L_h and is frozen with it in phase 2.
    """
    owner = {id(p): g for g, module in group_modules(model).items() for p in module.parameters()}
    if isinstance(getattr(model, "height_prior", None), nn.Parameter):
        owner[id(model.height_prior)] = "depth"
    for name, param in model.named_parameters():
        if id(param) not in owner:
            raise ValueError(f"parameter {name} belongs to none of the groups {list(GROUP_SYMBOLS)}")
        yield owner[id(param)], name, param


def set_train_modes(phase: Phase, model: nn.Module) -> None:
    """Trained groups to train mode, frozen ones to eval mode (a frozen DepthNet's batch-norm statistics stay fixed)."""
    for group, module in group_modules(model).items():
        module.train(group in phase.trainable)


def apply_phase(phase: Phase, model: nn.Module) -> list[nn.Parameter]:
    """Freeze everything `phase` does not train (no gradient, eval mode); return the trainable parameters."""
    set_train_modes(phase, model)
    trainable = []
    for group, _, param in named_group_parameters(model):
        param.requires_grad_(group in phase.trainable)
        if group in phase.trainable:
            trainable.append(param)
    return trainable


def phase_table() -> list[dict[str, str]]:
    """Table 1 plus the weight table as rows of strings (for printing / notebooks)."""
    rows = []
    for phase in PHASES:
        rows.append(
            {
                "phase": str(phase.index),
                "tasks": ", ".join(phase.tasks),
                "trains": "{" + ", ".join(GROUP_SYMBOLS[g] for g in phase.trainable) + "}",
                "residual": "on" if phase.residual_enabled else "zero",
                **{f"lambda_{k}": (f"{phase.weights[k]:g}" if k in phase.weights else "--") for k in LOSS_KEYS},
            }
        )
    return rows
