"""Training configuration: dataclasses loaded from YAML (`configs/*.yaml`) with dotted overrides.

A YAML file names only what differs from the defaults below; `--set train.lr=1e-4` (any number of
times) overrides a single field after the file is read, the value parsed as YAML (`1e-4`, `true`,
`[1, 2]`, `null`). Unknown sections or keys are errors, so a typo never silently trains with a
default. The defaults are the paper's settings (§4.1) wherever the paper gives one.

Two fingerprints identify what a checkpoint was trained with: `model_fingerprint` (the network
architecture: whether weights can be loaded) and `run_fingerprint` (everything that changes the
result of training: whether a run can be resumed). Fields in `RUNTIME_FIELDS` (where logs go,
progress bars, how often to validate, the device) change neither.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dacsac_lite.box_search import GEOMETRIC_WEIGHT, SEARCH_MARGIN
from dacsac_lite.losses import INCONSISTENCY_THRESHOLD
from dacsac_lite.objective import LossOptions
from dacsac_lite.pipeline import DEFAULT_HEIGHT_PRIOR, DEFAULT_SPLAT_UPSCALE, check_box_options
from dacsac_lite.train.phases import get_phase


@dataclass
class DataConfig:
    """Where the prepared sequences are and how snippets are made from them."""

    root: str = "out/synthetic"  # prepared-sequence folder (DESIGN §5)
    train_split: str = "train"
    val_split: str = "val"
    height: int = 256  # network input size; frames are resized to it
    width: int = 832
    snippet_length: int = 3  # target = middle frame, the others are sources
    augment: bool = True  # SC-SfMLearner: random horizontal flip, random scale (`scale_range`) and crop
    box_margin: float = 0.1  # each box grows by a random margin up to this fraction of its size (§4.1)
    # augment's random zoom: scale per axis uniform in [low, high], then a crop back to height x width (K follows);
    # SC-SfMLearner's [1.0, 1.15]; [1.0, 1.0] = no zoom (a departure: a single image cannot tell the zoom, so the
    # depth network sees a zoomed road at the same metres look nearer; 2000 phase-1 steps from the reference run's
    # 8000-step weights: held-out AbsRel 0.134 against 0.140, data_samples/checkpoints/README.md)
    scale_range: list[float] = field(default_factory=lambda: [1.0, 1.15])
    # resize factor of the training batches, cycled over a phase's steps (step k: scales[k % len(scales)]);
    # [1.0] = every step at height x width (the paper); e.g. [1.0, 0.625]: every other step at 5/8 the size
    # (a departure, mixed resolution: a wider capture range for the photometric loss; measured: the cars 0.03-0.04
    # AbsRel nearer, the rest a little worse, data_samples/checkpoints/README.md). Validation: full size.
    scales: list[float] = field(default_factory=lambda: [1.0])
    num_workers: int = 0


@dataclass
class ModelConfig:
    """Network architecture (`dacsac_lite.nets`) and the settings of the two-stage forward (`pipeline.DacsacModel`)."""

    preset: str = "paper"  # "paper" (ResNet18) or "lite" (CPU preset)
    dam_position: str = "last"  # "last", "every" or "none" (no DAM: ablations A1/A2)
    shared_encoder: bool = True
    imagenet_weights: str | None = None  # torchvision-format ResNet18 state dict file, never downloaded
    inverse_consistent_ego: bool = True  # one motion and its inverse from both ego calls (`pipeline.inverse_consistent_poses`)
    residual_scale: float = 0.01  # residual field = raw output x this x the pair's depth scale (`nets.motion`)
    refine_channels: int = 4  # least width of the residual decoder's refinement towers (Gordon et al.: 4)
    motion_mask: bool = False  # residual = field x sigmoid(mask logit), a fourth decoder channel (a departure)
    height_prior: float = DEFAULT_HEIGHT_PRIOR  # initial object height of L_h (depth units)
    learn_height_prior: bool = True  # the height prior is a parameter trained with DepthNet
    splat_upscale: int = DEFAULT_SPLAT_UPSCALE  # sub-pixel samples per side of the stage-1 forward warp
    inconsistency_threshold: float = INCONSISTENCY_THRESHOLD  # D_diff below which a pixel is consistent (L_mc's mask)
    residual_in_boxes: bool = False  # residual field zero outside the detection boxes (a departure; paper: dense)
    rigid_boxes: bool = False  # one translation per box x the motion mask (`pipeline.rigid_box_field`; a departure)
    box_search: bool = False  # rigid_boxes: each box's v_z found by a search in the forward pass (`box_search`; a departure)
    search_mask: bool = False  # box_search: a box pixel moves where a searched motion beats none (0 or 1; a departure)
    box_owner: str = "size"  # rigid_boxes: a pixel in several boxes moves with the largest box or the nearest in depth
    search_weight: float = GEOMETRIC_WEIGHT  # box_search: the search's cost L1 + this x D_diff (`box_search.search_z`)
    search_margin: float = SEARCH_MARGIN  # search_mask: how much cheaper than no motion a seed's best warp must be


@dataclass
class LossConfig(LossOptions):
    """Every option inside the losses (`objective.LossOptions`, one field each) and per-phase overrides of the
    supplement's loss weights, e.g. `weights: {phase3: {mr: 0.0}}` (no CSAC)."""

    weights: dict[str, dict[str, float]] = field(default_factory=dict)


@dataclass
class TrainConfig:
    """Optimisation (§4.1: Adam 1e-4, betas 0.9/0.999, batch 4, 1,000 snippets an epoch, 10 epochs a phase)."""

    phases: list[int] = field(default_factory=lambda: [1, 2, 3])
    epochs: list[int] = field(default_factory=lambda: [10, 10, 10])  # epochs of phase 1, 2, 3
    samples_per_epoch: int = 1000
    batch_size: int = 4  # global batch: split over the processes of a distributed run
    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    grad_clip: float = 0.0  # max gradient norm; 0 = no clipping
    seed: int = 0
    device: str = "auto"  # "auto", "cpu", "cuda", "cuda:1"
    num_threads: int = 0  # CPU threads of PyTorch; 0 = PyTorch's default (1 is fastest on a crowded machine)
    bf16: bool = False  # bf16 autocast (CUDA only)
    oracle: list[str] = field(default_factory=list)  # ground truth fed instead of predictions: "depth", "pose" (the ladder)
    freeze: list[str] = field(default_factory=list)  # parameter groups no phase trains (fine-tuning), e.g. ["motion_encoder", "ego_decoder"]
    out_dir: str = "runs/train"
    val_every: int = 0  # steps between validations; 0 = at the end of every epoch
    val_snippets: int = 32  # validation snippets (0 = the whole validation split)
    checkpoint_every: int = 0  # steps between checkpoints; 0 = at the end of every epoch
    log_every: int = 1  # steps between JSONL log lines
    progress: bool = True  # tqdm progress bars


@dataclass
class Config:
    """The whole configuration of a training run."""

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        validate(self)


RUNTIME_FIELDS = frozenset(
    {
        "data.num_workers",
        "train.device",
        "train.num_threads",
        "train.out_dir",
        "train.val_every",
        "train.val_snippets",
        "train.checkpoint_every",
        "train.log_every",
        "train.progress",
    }
)


def _non_finite(values: dict[str, Any]) -> list[str]:
    """Dotted keys of the NaN / inf numbers in nested dicts and lists."""
    bad = []
    for key, value in values.items():
        items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
        if isinstance(value, float) and not math.isfinite(value):
            bad.append(key)
        bad += [f"{key}.{k}" for k in _non_finite({str(k): v for k, v in items})]
    return bad


def validate(cfg: Config) -> None:
    """Raise ValueError for settings no run can use."""
    t, d = cfg.train, cfg.data
    bad = _non_finite(to_dict(cfg))
    if bad:
        raise ValueError(f"config values must be finite numbers; NaN or inf in {', '.join(bad)}")
    counts = {"train.log_every": (t.log_every, 1), "train.checkpoint_every": (t.checkpoint_every, 0),
              "train.val_every": (t.val_every, 0), "train.val_snippets": (t.val_snippets, 0),
              "train.num_threads": (t.num_threads, 0), "data.num_workers": (d.num_workers, 0)}
    for key, (value, least) in counts.items():
        if value < least:
            raise ValueError(f"{key} must be an integer >= {least}, got {value}")
    if not t.phases or any(p not in (1, 2, 3) for p in t.phases) or t.phases != sorted(set(t.phases)):
        raise ValueError(f"train.phases must be increasing phase numbers from {{1, 2, 3}}, got {t.phases}")
    if len(t.epochs) != 3 or any(e < 0 for e in t.epochs):
        raise ValueError(f"train.epochs must give 3 non-negative epoch counts (phase 1, 2, 3), got {t.epochs}")
    if t.batch_size < 1 or t.samples_per_epoch < t.batch_size:
        raise ValueError(
            f"need 1 <= train.batch_size <= train.samples_per_epoch, got {t.batch_size} and {t.samples_per_epoch}"
        )
    if t.lr <= 0 or len(t.betas) != 2 or not all(0 <= b < 1 for b in t.betas):
        raise ValueError(f"bad optimiser settings: lr={t.lr}, betas={t.betas}")
    if t.grad_clip < 0:
        raise ValueError(f"train.grad_clip must be >= 0 (0 = off), got {t.grad_clip}")
    if d.height < 16 or d.width < 16 or d.snippet_length < 2:
        raise ValueError(f"need data.height, data.width >= 16 and data.snippet_length >= 2, got {d}")
    if not 0 <= d.box_margin <= 1:
        raise ValueError(f"data.box_margin must be in [0, 1], got {d.box_margin}")
    if not d.scales or not all(isinstance(x, (int, float)) and 0 < x <= 1 for x in d.scales):
        raise ValueError(f"data.scales must be a non-empty list of factors in (0, 1], got {d.scales}")
    if min(round(x * d.height) for x in d.scales) < 16 or min(round(x * d.width) for x in d.scales) < 16:
        raise ValueError(f"data.scales {d.scales} make batches smaller than 16 pixels at {d.height}x{d.width}")
    if not (len(d.scale_range) == 2 and all(isinstance(x, (int, float)) for x in d.scale_range)
            and 1 <= d.scale_range[0] <= d.scale_range[1]):
        raise ValueError(f"data.scale_range must be [low, high] with 1 <= low <= high (the zoom only enlarges), got {d.scale_range}")
    m = cfg.model
    if not (m.residual_scale > 0 and m.residual_scale != float("inf")):
        raise ValueError(f"model.residual_scale must be a positive finite number, got {m.residual_scale}")
    if not (m.height_prior > 0 and m.height_prior != float("inf")) or m.splat_upscale < 1 or not m.inconsistency_threshold > 0:
        raise ValueError(f"need model.height_prior > 0, model.splat_upscale >= 1, model.inconsistency_threshold > 0, got {m}")
    if not set(t.oracle) <= {"depth", "pose"} or len(set(t.oracle)) != len(t.oracle):
        raise ValueError(f"train.oracle must list distinct ground truths from 'depth', 'pose', got {t.oracle}")
    if len(set(t.freeze)) != len(t.freeze):
        raise ValueError(f"train.freeze must list distinct parameter groups, got {t.freeze}")
    try:
        idle = [p for p in t.phases if not get_phase(p).without(t.freeze).trainable]
    except ValueError as err:  # a name that is no parameter group
        raise ValueError(f"train.freeze: {err}") from None
    if idle:
        raise ValueError(f"train.freeze {t.freeze} leaves phase(s) {idle} nothing to train")
    if cfg.model.dam_position not in ("last", "every", "none"):
        raise ValueError(f"model.dam_position must be 'last', 'every' or 'none', got {cfg.model.dam_position!r}")
    try:
        check_box_options(m.rigid_boxes, m.box_search, m.box_owner, m.search_mask, m.search_weight, m.search_margin)
    except ValueError as err:
        raise ValueError(f"model.{err}") from None
    unknown = set(cfg.loss.weights) - {"phase1", "phase2", "phase3"}
    if unknown:
        raise ValueError(f"loss.weights has unknown phases {sorted(unknown)}; use phase1, phase2, phase3")
    for phase, weights in cfg.loss.weights.items():
        bad = {k: v for k, v in weights.items() if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0}
        if bad:
            raise ValueError(f"loss.weights.{phase} must map loss keys to non-negative numbers, got {bad}")


def to_dict(cfg: Config) -> dict[str, Any]:
    """The configuration as nested plain containers (YAML/JSON/checkpoint friendly)."""
    return dataclasses.asdict(cfg)


_SCALARS = {"int": int, "float": float, "bool": bool, "str": str}


def _coerce(name: str, kind: str, value: Any) -> Any:
    """Check `value` against a field's annotation (`float`, `list[int]`, `str | None`, ...) and convert.

    Numbers written as strings are accepted for float fields because YAML 1.1 reads `1e-4` as a string.
    """
    if kind.endswith(" | None"):
        return None if value is None else _coerce(name, kind[: -len(" | None")], value)
    if kind.startswith("list["):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{name} must be a list, got {value!r}")
        return [_coerce(name, kind[5:-1], v) for v in value]
    if kind.startswith("dict[str, "):
        if not isinstance(value, dict):
            raise ValueError(f"{name} must be a mapping, got {value!r}")
        return {str(k): _coerce(f"{name}.{k}", kind[len("dict[str, ") : -1], v) for k, v in value.items()}
    target = _SCALARS[kind]
    if target is float and isinstance(value, (int, float, str)) and not isinstance(value, bool):
        try:
            return float(value)
        except ValueError:
            pass
    elif target is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(value, target):
        return value
    raise ValueError(f"{name} must be of type {kind}, got {value!r}")


def from_dict(values: dict[str, Any]) -> Config:
    """Build a Config from nested dicts naming only non-default fields; unknown keys and wrong types raise."""
    sections = {}
    for f in dataclasses.fields(Config):
        given = values.get(f.name) or {}
        if not isinstance(given, dict):
            raise ValueError(f"config section '{f.name}' must be a mapping, got {given!r}")
        kinds = {x.name: x.type for x in dataclasses.fields(f.default_factory)}
        unknown = set(given) - set(kinds)
        if unknown:
            raise ValueError(f"unknown key(s) {sorted(unknown)} in section '{f.name}'; known: {sorted(kinds)}")
        coerced = {k: _coerce(f"{f.name}.{k}", kinds[k], v) for k, v in given.items()}
        sections[f.name] = f.default_factory(**coerced)
    unknown = set(values) - set(sections)
    if unknown:
        raise ValueError(f"unknown config section(s) {sorted(unknown)}; sections are {sorted(sections)}")
    return Config(**sections)


def apply_overrides(values: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply `section.key=value` (or deeper: `loss.weights.phase3.mr=0`) to nested dicts; values are YAML."""
    values = json.loads(json.dumps(values))
    for item in overrides:
        key, sep, raw = item.partition("=")
        path = key.strip().split(".")
        if not sep or len(path) < 2 or not all(path):
            raise ValueError(f"override {item!r} must look like section.key=value, e.g. train.lr=1e-4")
        node = values
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r}: {part!r} is not a section")
        try:
            node[path[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as err:
            raise ValueError(f"override {item!r}: the value is not valid YAML ({_yaml_problem(err)})") from None
    return values


def _yaml_problem(err: yaml.YAMLError) -> str:
    """A YAML error in one line, without PyYAML's `"<unicode string>"` source name."""
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else problem


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML file at `path` (if given), then the dotted `overrides`."""
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        try:
            values = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise ValueError(f"config file {path} is not valid YAML: {_yaml_problem(err)}") from None
        if not isinstance(values, dict):
            raise ValueError(f"config file {path} must hold a mapping of sections, got {type(values).__name__}")
    merged = apply_overrides(values, overrides or [])
    try:
        return from_dict(merged)
    except ValueError as err:
        raise ValueError(f"{_source(values, path, overrides or [])}: {err}") from None


def _source(values: dict[str, Any], path: Path | None, overrides: list[str]) -> str:
    """Where a bad config value comes from: the file (if it alone fails) or the `--set` overrides."""
    try:
        from_dict(values)
    except ValueError:
        return f"config file {path}" if path is not None else "config"
    return f"--set {' '.join(overrides)}" if overrides else "config"


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the full configuration (every field) as YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


def flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dict -> `{"section.key": value}` (dict-valued fields stay whole)."""
    flat = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not prefix:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


# Fields added after checkpoints were published, with the value the code had before them: at that value a
# field is left out of the fingerprints (old checkpoints keep theirs) and a config without it reads as it.
LEGACY_DEFAULTS: dict[str, Any] = {
    "model.residual_scale": 0.01, "model.refine_channels": 4, "model.motion_mask": False, "model.height_prior": 1.5,
    "model.learn_height_prior": True, "model.splat_upscale": 2, "model.inconsistency_threshold": 0.1, "model.residual_in_boxes": False,
    "model.rigid_boxes": False, "model.box_search": False, "model.box_owner": "size", "model.search_mask": False, "model.search_weight": 100.0, "model.search_margin": 0.3, "loss.gammas": [0.3, 1.5], "loss.inconsistency_threshold": None, "loss.mask_disoccluded": True, "loss.auto_mask": False,
    "loss.tau": 0.1, "loss.csac_alpha": 30.0, "loss.csac_beta": 0.2, "loss.csac_hypotheses": 32, "loss.csac_eps": 0.001,
    "loss.csac_relative_floor": 0.0, "loss.csac_attract": 0.0, "loss.ssim_window": 3, "loss.photometric_blur": [],
    "loss.motion_normalization": "none", "loss.ms_norm": "l2", "loss.mr_gate": "none", "loss.height_depth": "box", "loss.camera_height": 1.65, "loss.min_reprojection": False, "loss.ramp_steps": {}, "train.oracle": [],
    "train.freeze": [], "data.scales": [1.0], "data.scale_range": [1.0, 1.15],
}


def _digest(flat: dict[str, Any]) -> str:
    flat = {k: v for k, v in flat.items() if k not in LEGACY_DEFAULTS or v != LEGACY_DEFAULTS[k]}
    return hashlib.sha256(json.dumps(flat, sort_keys=True).encode()).hexdigest()[:16]


NOT_ARCHITECTURE = frozenset(
    {"model.imagenet_weights", "model.height_prior", "model.learn_height_prior", "model.splat_upscale",
     "model.inconsistency_threshold", "model.residual_in_boxes", "model.rigid_boxes",
     "model.box_search", "model.box_owner", "model.search_mask", "model.search_weight", "model.search_margin"}
)  # model fields that do not change which weights a model has


def _flat_config(cfg: Config | Mapping[str, Any]) -> dict[str, Any]:
    """A config (or one saved as nested dicts, e.g. a checkpoint's) as dotted keys, fields it predates at their old value."""
    return {**LEGACY_DEFAULTS, **flatten(dict(cfg) if isinstance(cfg, Mapping) else to_dict(cfg))}


def model_fingerprint(cfg: Config | Mapping[str, Any]) -> str:
    """Hash of the architecture fields (`model.*` except `NOT_ARCHITECTURE`): equal -> weights load."""
    flat = {k: v for k, v in _flat_config(cfg).items() if k.startswith("model.") and k not in NOT_ARCHITECTURE}
    return _digest(flat)


def run_fingerprint(cfg: Config | Mapping[str, Any]) -> str:
    """Hash of every field that changes training results: equal -> a run can be resumed."""
    return _digest({k: v for k, v in _flat_config(cfg).items() if k not in RUNTIME_FIELDS})


def config_differences(saved: dict[str, Any], cfg: Config, only: str | None = None) -> list[str]:
    """Lines `key: saved -> current` for fields that differ (ignoring RUNTIME_FIELDS), optionally one section."""
    a, b = flatten(saved), flatten(to_dict(cfg))
    keys = sorted((set(a) | set(b)) - RUNTIME_FIELDS)
    if only is not None:
        keys = [k for k in keys if k.startswith(f"{only}.")]
    a, b = {**LEGACY_DEFAULTS, **a}, {**LEGACY_DEFAULTS, **b}
    return [f"{k}: {a.get(k, '<missing>')!r} -> {b.get(k, '<missing>')!r}" for k in keys if a.get(k) != b.get(k)]
