"""Test helper: what a forward call could leave on a module."""

import torch


def public_state(module: torch.nn.Module) -> dict[str, dict[str, str]]:
    """repr of every public attribute of every submodule (parameters and buffers aside): what a call could write."""
    return {name: {k: repr(v) for k, v in vars(m).items() if not k.startswith("_")} for name, m in module.named_modules()}
