"""Checkpoints: networks, optimiser, phase, position in the data and every random-number state.

A checkpoint is a dict of plain containers and tensors written with `torch.save` and read with
`torch.load(weights_only=True)`, which never unpickles arbitrary objects (a checkpoint from the
internet cannot run code). Numpy's random state is stored as a tensor for that reason.

Keys: `format`, `version`, `config` (the full config as nested dicts), `model_fingerprint`,
`run_fingerprint` (see `config.py`), `model` (the `DacsacModel` state dict: `depth_net.*`,
`motion_net.*`, `height_prior`), and for a training
checkpoint `optimizer` (state dict), `progress` (`phase`, `epoch`, `step` (in the epoch),
`global_step`, `done`) and `rng` (`python`, `numpy`, `torch`, `cuda`). A weights-only checkpoint
(`half=True` stores floating tensors as fp16, e.g. the committed pretrained one) has no optimiser,
progress or RNG and can initialise or evaluate networks, not resume a run.

`checksum` is the SHA-256 of every tensor of the checkpoint (`tensor_checksum`), checked on load: a file
whose bytes changed (a bad disk, a broken copy) is refused instead of running with damaged weights.
Checkpoints written before the checksum existed have none and load as before.

Writing is atomic and durable: the payload goes to a temporary file that is flushed and fsync'ed, then
renamed over the target and the folder is fsync'ed. Without the fsyncs a power loss shortly after the
rename can leave the new name pointing at a file whose data never reached the disk (zero-length or
zero-filled on ext4/XFS with delayed allocation): both the old and the new checkpoint lost.
"""

from __future__ import annotations

import hashlib
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from dacsac_lite.train.config import Config, config_differences, model_fingerprint, run_fingerprint, to_dict

FORMAT = "dacsac-lite-checkpoint"
VERSION = 1


class CheckpointMismatch(ValueError):
    """The checkpoint was written with a configuration that cannot be used with the current one."""


def rng_state() -> dict[str, Any]:
    """Every random state the training touches: python, numpy (global), torch CPU and CUDA."""
    _, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached_gaussian": float(gauss)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states saved by `rng_state`."""
    random.setstate(state["python"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def tensor_checksum(obj: Any) -> str:
    """SHA-256 (hex) over every tensor in nested dicts / lists / tuples: its path, dtype, shape and bytes."""
    digest = hashlib.sha256()

    def visit(path: str, value: Any) -> None:
        if isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous()
            digest.update(f"{path}|{t.dtype}|{list(t.shape)}|".encode())
            digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            for k in sorted(value, key=str):
                visit(f"{path}/{k}", value[k])
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                visit(f"{path}/{i}", v)

    visit("", obj)
    return digest.hexdigest()


def _fsync_folder(folder: Path) -> None:
    """Make a rename in `folder` durable (POSIX; a no-op where folders cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _half(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.half() if v.is_floating_point() else v for k, v in state.items()}


def save_checkpoint(
    path: str | Path,
    cfg: Config,
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    progress: dict[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write a checkpoint atomically (temporary file, then rename); with `progress` also optimiser and RNG states."""
    if (optimizer is None) != (progress is None):
        raise ValueError("a training checkpoint needs both optimizer and progress; a weights-only one neither")
    state = model.state_dict()
    payload: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "config": to_dict(cfg),
        "model_fingerprint": model_fingerprint(cfg),
        "run_fingerprint": run_fingerprint(cfg),
        "model": _half(state) if half else state,
    }
    if progress is not None:
        payload.update(optimizer=optimizer.state_dict(), progress=dict(progress), rng=rng_state())
    payload["checksum"] = tensor_checksum(payload)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_folder(path.parent)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with `torch.load(weights_only=True)` onto the CPU and check its format."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means "not one of ours"
        raise ValueError(f"{path} is not a dacsac-lite checkpoint (weights-only load failed: {err})") from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{path} is not a dacsac-lite checkpoint (no '{FORMAT}' format tag)")
    if ckpt.get("version") != VERSION:
        raise ValueError(f"{path} has checkpoint version {ckpt.get('version')}, this code reads version {VERSION}")
    stored = ckpt.pop("checksum", None)  # None: written before checksums existed
    if stored is not None and stored != tensor_checksum(ckpt):
        raise ValueError(f"{path} is damaged: its tensors do not match the checksum stored with them")
    return ckpt


def check_config(ckpt: dict[str, Any], cfg: Config, resume: bool) -> None:
    """Raise CheckpointMismatch, naming the differing fields, if `ckpt` does not fit `cfg`.

    resume=True needs the same run fingerprint (every field that changes training) and a training
    checkpoint; resume=False (initialise or evaluate) needs only the same architecture.
    """
    if resume and "progress" not in ckpt:
        raise CheckpointMismatch("this is a weights-only checkpoint: it can initialise networks, not resume a run")
    fingerprint = run_fingerprint if resume else model_fingerprint
    if fingerprint(ckpt["config"]) != fingerprint(cfg):  # recomputed: a checkpoint predating a field still fits
        diff = config_differences(ckpt["config"], cfg, only=None if resume else "model")
        what = "resume this run" if resume else "load these weights"
        raise CheckpointMismatch(
            f"checkpoint comes from another config, cannot {what}; differing fields (checkpoint -> current):\n  "
            + "\n  ".join(diff or ["(fields match but the fingerprint differs: checkpoint from another code version)"])
        )


def load_model(ckpt: dict[str, Any], model: nn.Module) -> None:
    """Copy the checkpoint's weights into a `DacsacModel` (fp16 ones are cast to the model's dtype)."""
    model.load_state_dict(ckpt["model"])
