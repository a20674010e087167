"""The trainer: the phases of Table 1 in order (or some alone, from a checkpoint), with resumable checkpoints.

One phase (`run_phase`) = a fresh Adam over the parameters the phase trains (`phases.apply_phase`), then
`epochs[phase - 1]` epochs of `samples_per_epoch` snippets; each step is

    outputs = model(batch, residual_enabled=phase.residual_enabled)     # §3.1, residual zero in phase 1
    total, terms = objective(outputs, batch, phase.weights)              # Eq. 6 (`TrainingObjective`)
    backward, optional gradient clipping, Adam step                      # skipped if loss/gradient not finite

A step is skipped (and logged as a `skip` record naming the term) when its loss or gradient is not finite, or
when the forward pass meets NaN / inf (an input check of the networks or losses: parameters that a diverging
step broke). `max_bad_steps` skipped steps in a row stop the run with `TrainingDiverged`, naming the step and
the term; no checkpoint or validation runs during such a streak, so the last checkpoint is the last good one.
A loss `DIVERGENCE_FACTOR` times the lowest of its phase warns (`RuntimeWarning` and a `warn` record), once
a phase.

Reproducibility: data order comes from `EpochBatchSampler` (seeded, position checkpointed), augmentation
from the dataset's per-item generators, every global random state is checkpointed, and validation runs
inside `torch.random.fork_rng` so it changes nothing. Hence on the CPU a run interrupted and resumed
(`Trainer(cfg, resume=path).fit()`) ends with exactly the weights of the uninterrupted run.

Outputs in `train.out_dir`: `config.yaml`, `log.jsonl` (`runlog.RunLog`), `last.pt` (latest checkpoint),
`phase<N>.pt` (end of each phase). `prepare_run_folder` keeps a new run out of a folder that holds anything.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import random
import shutil
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from dacsac_lite.data.folders import SequenceFolder, collate_snippets, resize_batch
from dacsac_lite.nets import DepthNet, MotionNet
from dacsac_lite.objective import LossOptions, objective, ramped_weights
from dacsac_lite.outputs import UsageError, is_empty
from dacsac_lite.pipeline import DacsacModel, oracle_overrides
from dacsac_lite.train.checkpoint import check_config, load_checkpoint, load_model, save_checkpoint, set_rng_state
from dacsac_lite.train.config import Config, TrainConfig, from_dict, save_config
from dacsac_lite.train.distributed import all_finite, barrier, init_distributed, pick_device
from dacsac_lite.train.phases import Phase, apply_phase, get_phase
from dacsac_lite.train.runlog import RunLog
from dacsac_lite.train.sampler import EpochBatchSampler
from dacsac_lite.train.validation import evenly_spaced_batches, to_device, validate
from dacsac_lite.valuecheck import internal

EPOCH_STRIDE = 1000  # data epoch of (phase p, epoch e) = p * EPOCH_STRIDE + e: new draws in every phase
MAX_BAD_STEPS = 5  # skipped (non-finite) steps in a row that stop a run
DIVERGENCE_FACTOR = 1e3  # a loss this many times the lowest of its phase warns
RUN_FILES = frozenset({"config.yaml", "log.jsonl", "last.pt", "phase1.pt", "phase2.pt", "phase3.pt", "tensorboard"})


def make_optimizer(params: Sequence[torch.nn.Parameter], train: TrainConfig) -> torch.optim.Adam:
    """§4.1's Adam (`train.lr`, `train.betas`) over `params`, PyTorch's fused kernel (one pass over all the tensors).

    The same update as PyTorch's per-tensor loop to float round-off, about 3x faster on one CPU thread over the
    lite networks' 247 tensors (`benchmarks/bench_train.py`, "Adam step").
    """
    return torch.optim.Adam(params, lr=train.lr, betas=tuple(train.betas), fused=True)


class TrainingDiverged(RuntimeError):
    """`max_bad_steps` optimiser steps in a row were skipped: the loss, its gradient or the forward went non-finite."""


def prepare_run_folder(out_dir: str | Path, resume: str | Path | None = None, overwrite: bool = False) -> None:
    """Keep a run from clobbering `out_dir`: UsageError if it is not empty, unless `resume` lies in it (the
    run continues) or `overwrite` (a previous run's files, `RUN_FILES`, are removed; other files stay)."""
    out = Path(out_dir)
    if is_empty(out) or (resume is not None and Path(resume).resolve().parent == out.resolve()):
        return
    if not out.is_dir():
        raise UsageError(f"training output folder {out} is a file")
    if not overwrite:
        hint = f"continue it with --resume {out / 'last.pt'}, " if (out / "last.pt").is_file() else ""
        raise UsageError(f"training output folder {out} is not empty; {hint}choose a new --out, or pass --overwrite "
                         "to start a new run there (removes the old run's checkpoints and log)")
    for name in RUN_FILES:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


def is_non_finite_error(err: ValueError) -> bool:
    """True for the input checks of the networks, losses and geometry that meet NaN / inf (or a broken parameter)."""
    return "NaN or inf" in str(err) or "finite" in str(err)


def build_model(cfg: Config) -> DacsacModel:
    """DepthNet + MotionNet of `cfg.model` in a `DacsacModel`."""
    m = cfg.model
    depth = DepthNet(preset=m.preset, pretrained=m.imagenet_weights)
    motion = MotionNet(preset=m.preset, dam_position=m.dam_position, shared_encoder=m.shared_encoder,
                       pretrained=m.imagenet_weights, residual_scale=m.residual_scale,
                       refine_channels=m.refine_channels, motion_mask=m.motion_mask)
    return DacsacModel(
        depth, motion, preset=m.preset, height_prior=m.height_prior, learn_height_prior=m.learn_height_prior,
        splat_upscale=m.splat_upscale, inconsistency_threshold=m.inconsistency_threshold,
        inverse_consistent_ego=m.inverse_consistent_ego, residual_in_boxes=m.residual_in_boxes,
        rigid_boxes=m.rigid_boxes, box_search=m.box_search, box_owner=m.box_owner,
        search_mask=m.search_mask, search_weight=m.search_weight, search_margin=m.search_margin,
    )


def build_dataset(cfg: Config, split: str, train: bool) -> SequenceFolder:
    """Snippets of `split`; training ones augmented (SC-SfMLearner); every box with the random margin of §4.1.

    Validation boxes carry the margin too (drawn once, the same in every validation): the boxes a detector
    would give, so the motion metrics and their box-alone baseline are measured on the boxes the model sees.
    """
    d = cfg.data
    return SequenceFolder(
        d.root, split=split, sequence_length=d.snippet_length, augment=train and d.augment,
        height=d.height, width=d.width, seed=cfg.train.seed, box_margin=d.box_margin, scale_range=tuple(d.scale_range),
    )


def model_from_checkpoint(ckpt: dict, device: str | torch.device = "cpu") -> tuple[DacsacModel, Config]:
    """The model of a loaded checkpoint (training or weights-only) and the config it was trained with, in eval mode.

    The config's ImageNet file is dropped (the weights come from the checkpoint): the machine that loads a
    model need not have the file it was initialised from.
    """
    cfg = from_dict(ckpt["config"])
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, imagenet_weights=None))
    model = build_model(cfg)
    load_model(ckpt, model)
    return model.to(device).eval(), cfg


def load_trained_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[DacsacModel, Config]:
    """`model_from_checkpoint` of the checkpoint file at `path`."""
    return model_from_checkpoint(load_checkpoint(path), device)


def phase_of(cfg: Config, index: int) -> Phase:
    """Phase `index` of the table with the config's loss-weight overrides, less the groups of `train.freeze`."""
    return get_phase(index).with_weights(cfg.loss.weights.get(f"phase{index}", {})).without(cfg.train.freeze)


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (every device)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class TrainingObjective(torch.nn.Module):
    """The model and Eq. 6 as one module: `(batch) -> (total, terms)`, the unit DistributedDataParallel wraps.

    DDP then sees the loss as the output and finds unused parameters (the "res" DAM blocks in phase 1) from it.
    """

    def __init__(self, model: DacsacModel, options: LossOptions | None = None, oracle: Sequence[str] = ()) -> None:
        super().__init__()
        self.model = model
        self.options = options
        self.oracle = tuple(oracle)

    def forward(self, batch: dict, phase: Phase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        overrides = oracle_overrides(batch, self.oracle)
        outputs = self.model(batch, residual_enabled=phase.residual_enabled, overrides=overrides)
        return objective(outputs, batch, phase.weights, self.options)


class Trainer:
    """Runs `cfg.train.phases`; `resume=` a training checkpoint continues it, `init=` any checkpoint sets the weights."""

    def __init__(self, cfg: Config, resume: str | Path | None = None, init: str | Path | None = None) -> None:
        if resume is not None and init is not None:
            raise ValueError("give resume= (continue a run) or init= (start from weights), not both")
        self.cfg = cfg
        self.dist = init_distributed()
        self.device = pick_device(cfg.train.device, self.dist)
        if cfg.train.num_threads > 0:
            torch.set_num_threads(cfg.train.num_threads)
        if cfg.train.bf16 and self.device.type != "cuda":
            raise ValueError("train.bf16 (bf16 autocast) needs a CUDA device")
        seed_everything(cfg.train.seed)
        self.model = build_model(cfg).to(self.device)
        self.train_set = build_dataset(cfg, cfg.data.train_split, train=True)
        self.val_set = build_dataset(cfg, cfg.data.val_split, train=False) if self._has_split(cfg.data.val_split) else None
        self.sampler = EpochBatchSampler(
            len(self.train_set), cfg.train.samples_per_epoch, cfg.train.batch_size, cfg.train.seed,
            self.dist.rank, self.dist.world_size,
        )
        self.out_dir = Path(cfg.train.out_dir)
        self.progress: dict[str, Any] = {"phase": cfg.train.phases[0], "epoch": 0, "step": 0, "global_step": 0, "done": []}
        self.last_metrics: dict[str, float] = {}
        self.max_bad_steps = MAX_BAD_STEPS
        self.bad_steps = 0  # skipped steps in a row
        self.last_checkpoint: tuple[Path, int] | None = None  # (path, global step) of the latest checkpoint
        self._lowest_loss: dict[int, float] = {}  # phase -> lowest loss so far
        self._warned: set[int] = set()  # phases whose diverging loss was reported
        self._resume_state: dict[str, Any] | None = None
        if resume is not None or init is not None:
            ckpt = load_checkpoint(resume if resume is not None else init)
            check_config(ckpt, cfg, resume=resume is not None)
            load_model(ckpt, self.model)
            if resume is not None:
                self.progress = dict(ckpt["progress"])
                self._resume_state = ckpt
        self.log = RunLog(self.out_dir, enabled=self.dist.is_main)
        if self.dist.is_main:
            save_config(cfg, self.out_dir / "config.yaml")
            if resume is not None:
                self.log.truncate(self.progress["global_step"])
        if self._resume_state is not None:
            set_rng_state(self._resume_state["rng"])

    def _has_split(self, split: str) -> bool:
        """True where `<root>/<split>.txt` exists and names at least one sequence (an empty file: no split)."""
        path = Path(self.cfg.data.root) / f"{split}.txt"
        return path.is_file() and any(line.strip() for line in path.read_text().splitlines())

    # ------------------------------------------------------------------------------------------
    # The loop
    # ------------------------------------------------------------------------------------------

    def fit(self, max_steps: int | None = None) -> dict[str, float]:
        """Run the remaining phases; stop (with a checkpoint) after `max_steps` optimiser steps in all.

        Returns the metrics of the last validation (empty without a validation split).
        """
        try:
            if self.progress["global_step"] == 0 and not self.progress["done"]:
                self._validate(self.cfg.train.phases[0])
            for index in self.cfg.train.phases:
                if index in self.progress["done"]:
                    continue
                if not self.run_phase(index, max_steps):
                    break
        finally:
            self.log.close()
        return self.last_metrics

    def run_phase(self, index: int, max_steps: int | None = None) -> bool:
        """Train phase `index` to its end (True) or until `max_steps` global steps (False, checkpoint written)."""
        t = self.cfg.train
        phase = phase_of(self.cfg, index)
        params = apply_phase(phase, self.model)
        optimizer = make_optimizer(params, t)
        resuming = self._resume_state is not None and self.progress["phase"] == index
        if resuming:
            optimizer.load_state_dict(self._resume_state["optimizer"])
        else:
            self.progress.update(phase=index, epoch=0, step=0)
        self._resume_state = None
        net = self._wrap()
        epochs = t.epochs[index - 1]
        total_steps = epochs * self.sampler.steps_per_epoch
        done_steps = self.progress["epoch"] * self.sampler.steps_per_epoch + self.progress["step"]
        bar = tqdm(total=total_steps, initial=done_steps, desc=f"phase {index}", disable=not (t.progress and self.dist.is_main))
        try:
            while self.progress["epoch"] < epochs:
                for batch in self._epoch_batches(index):
                    if max_steps is not None and self.progress["global_step"] >= max_steps:
                        self._save(optimizer, "last.pt")
                        return False
                    step = self.progress["epoch"] * self.sampler.steps_per_epoch + self.progress["step"]
                    weights = ramped_weights(phase.weights, self.cfg.loss.ramp_steps, step)
                    batch = self._at_scale(batch, step)
                    loss = self.train_step(net, phase.with_weights(weights), params, optimizer, batch)
                    self.progress["step"] += 1
                    self.progress["global_step"] += 1
                    bar.update(1)
                    if loss is not None:
                        bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
                    self._periodic(index, optimizer, end_of_epoch=False)
                self.progress.update(epoch=self.progress["epoch"] + 1, step=0)
                self._periodic(index, optimizer, end_of_epoch=True)
        finally:
            bar.close()
        self.progress["done"] = sorted(set(self.progress["done"]) | {index})
        self._save(optimizer, f"phase{index}.pt")
        self._save(optimizer, "last.pt")
        return True

    def _at_scale(self, batch: dict, step: int) -> dict:
        """The batch of step `step` of a phase at its factor of `data.scales` (cycled; 1.0: unchanged)."""
        scales = self.cfg.data.scales
        factor = scales[step % len(scales)]
        if factor == 1.0:
            return batch
        H, W = batch["images"].shape[-2:]
        return resize_batch(batch, round(factor * H), round(factor * W))

    def _wrap(self) -> torch.nn.Module:
        """`TrainingObjective`, inside DistributedDataParallel in a multi-process run (per phase: trainable sets differ)."""
        net = TrainingObjective(self.model, self.cfg.loss, self.cfg.train.oracle)
        if not self.dist.enabled:
            return net
        ids = [self.device.index] if self.device.type == "cuda" else None
        return DistributedDataParallel(net, device_ids=ids, find_unused_parameters=True)

    def _epoch_batches(self, index: int) -> Iterator[dict]:
        """The remaining batches of the current epoch of phase `index` (from the checkpointed position)."""
        data_epoch = index * EPOCH_STRIDE + self.progress["epoch"]
        self.sampler.set_position(data_epoch, self.progress["step"])
        self.train_set.set_epoch(data_epoch)
        loader = DataLoader(
            self.train_set, batch_sampler=self.sampler, collate_fn=collate_snippets,
            num_workers=self.cfg.data.num_workers, generator=torch.Generator().manual_seed(self.cfg.train.seed),
            pin_memory=self.device.type == "cuda",
        )
        yield from loader

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.cfg.train.bf16:
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def train_step(
        self, net: torch.nn.Module, phase: Phase, params: list[torch.nn.Parameter],
        optimizer: torch.optim.Optimizer, batch: dict,
    ) -> float | None:
        """One optimiser step on `batch`; returns the total loss, or None when the step was skipped.

        A skipped step leaves the model exactly as it was: its batch-norm statistics, which the forward
        pass already updated (with NaN, if the forward produced any), are put back.
        """
        batch = to_device(batch, self.device)
        buffers = {name: b.clone() for name, b in self.model.named_buffers()}
        reason = None
        try:
            with self._autocast(), internal():  # no value checks (host syncs) inside: `all_finite` below sees a NaN
                total, terms = net(batch, phase)
        except ValueError as err:  # an input check met NaN / inf: parameters a diverging step broke
            if not is_non_finite_error(err):
                raise
            reason = "non-finite forward: " + " ".join(str(err).split())
            total, terms = torch.full((), math.nan, device=self.device), {}
        record = {"phase": phase.index, "epoch": self.progress["epoch"], "global_step": self.progress["global_step"] + 1}
        values = {k: float(v.detach()) for k, v in terms.items()}
        if not all_finite(total, self.dist):
            bad = [f"{k}={v}" for k, v in values.items() if not math.isfinite(v)]
            reason = reason or f"non-finite loss ({', '.join(bad) or 'total=' + str(float(total.detach()))})"
        else:
            total.backward()
            grads = [p.grad for p in params if p.grad is not None]
            norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros(())
            if not torch.isfinite(norm):
                names = {id(p): n for n, p in self.model.named_parameters()}
                bad = [names.get(id(p), "?") for p in params if p.grad is not None and not torch.isfinite(p.grad).all()]
                reason = f"non-finite gradient (of {', '.join(bad[:3]) or 'the total'})"
        if reason is not None:
            optimizer.zero_grad(set_to_none=True)
            with torch.no_grad():
                for name, b in self.model.named_buffers():
                    b.copy_(buffers[name])
            self.log.write("skip", **record, reason=reason, terms=values)
            self._count_bad_step(record, reason)
            return None
        self.bad_steps = 0
        if self.cfg.train.grad_clip > 0:
            torch.nn.utils.clip_grads_with_norm_(params, self.cfg.train.grad_clip, norm)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        loss = float(total.detach())
        if record["global_step"] % self.cfg.train.log_every == 0:
            self.log.write("train", **record, loss=loss, terms=values, grad_norm=float(norm), lr=optimizer.param_groups[0]["lr"])
        self._watch_loss(record, loss)
        return loss

    def _count_bad_step(self, record: dict, reason: str) -> None:
        """Count a skipped step; `max_bad_steps` in a row raise TrainingDiverged naming the step and the term."""
        self.bad_steps += 1
        if self.bad_steps < self.max_bad_steps:
            return
        kept = (f"the last checkpoint, {self.last_checkpoint[0]} (step {self.last_checkpoint[1]}), was written before "
                "the first skipped step" if self.last_checkpoint else "no checkpoint was written")
        raise TrainingDiverged(
            f"training diverged: {self.bad_steps} steps in a row skipped, the last at step {record['global_step']} "
            f"(phase {record['phase']}): {reason}; {kept} (lower train.lr?)"
        )

    def _watch_loss(self, record: dict, loss: float) -> None:
        """Warn (once a phase) when the loss is `DIVERGENCE_FACTOR` times the lowest of its phase so far."""
        phase = record["phase"]
        lowest = self._lowest_loss.setdefault(phase, loss)
        if phase not in self._warned and lowest > 0 and loss > DIVERGENCE_FACTOR * lowest:
            message = (f"step {record['global_step']} (phase {phase}): loss {loss:.3g} is {loss / lowest:.3g} times "
                       f"the lowest of the phase ({lowest:.3g}); the run is diverging (lower train.lr?)")
            warnings.warn(message, RuntimeWarning, stacklevel=2)
            self.log.write("warn", **record, message=message)
            self._warned.add(phase)
        self._lowest_loss[phase] = min(lowest, loss)

    # ------------------------------------------------------------------------------------------
    # Validation and checkpoints
    # ------------------------------------------------------------------------------------------

    def _periodic(self, index: int, optimizer: torch.optim.Optimizer, end_of_epoch: bool) -> None:
        """Validate and checkpoint every `val_every` / `checkpoint_every` steps, or at epoch ends when those are 0."""
        t, step = self.cfg.train, self.progress["global_step"]
        if self.bad_steps:  # the model may be broken: keep the last good checkpoint, validate nothing
            return
        if (t.val_every == 0) == end_of_epoch and (end_of_epoch or step % t.val_every == 0):
            self._validate(index)
        if (t.checkpoint_every == 0) == end_of_epoch and (end_of_epoch or step % t.checkpoint_every == 0):
            self._save(optimizer, "last.pt")

    def validation_batches(self) -> Iterator[dict]:
        """Collated batches of `val_snippets` snippets spread evenly over the validation split (all when 0)."""
        size = max(self.cfg.train.batch_size // self.dist.world_size, 1)
        return iter(evenly_spaced_batches(self.val_set, self.cfg.train.val_snippets, size, self.cfg.data.num_workers))

    def _validate(self, index: int) -> None:
        """Validation metrics (rank 0; the others wait), logged as a `val` record; random states untouched."""
        if self.val_set is not None and self.dist.is_main:
            devices = [self.device.index or 0] if self.device.type == "cuda" else []
            with torch.random.fork_rng(devices=devices):
                metrics = validate(self.model, self.validation_batches(), get_phase(index).residual_enabled,
                                   oracle=self.cfg.train.oracle, options=self.cfg.loss)
            self.last_metrics = {k: v for k, v in metrics.items() if not math.isnan(v)}
            self.log.write("val", phase=index, epoch=self.progress["epoch"], global_step=self.progress["global_step"], **metrics)
        barrier(self.dist)

    def _save(self, optimizer: torch.optim.Optimizer, name: str) -> None:
        """Training checkpoint `out_dir/name` (rank 0 writes, every rank waits)."""
        if self.dist.is_main:
            save_checkpoint(self.out_dir / name, self.cfg, self.model, optimizer, self.progress)
        self.last_checkpoint = (self.out_dir / name, self.progress["global_step"])
        barrier(self.dist)
