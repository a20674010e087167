"""The paper's objective (Eq. 6) over a `PipelineOutput`, and the options inside its losses.

`objective(outputs, batch, weights, options)` adds `lambda_k L_k` for the keys `p, g, s, h` (L^{p1}) and
`mr, ms, mp, mc` (L^{p2}) of Eq. 6, each loss one function of `dacsac_lite.losses`. `LossOptions` holds every
choice inside those losses; its defaults are the paper's values where the paper gives one, and every field is
reachable from a config (`loss.<field>` in YAML, `--set loss.<field>=...`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from dacsac_lite.csac import DEFAULT_NUM_HYPOTHESES
from dacsac_lite.csac import EPS as CSAC_EPS
from dacsac_lite.geometry import inverse_warp
from dacsac_lite.losses import (
    MS_NORMS,
    PAPER_GAMMAS,
    SSIM_WINDOW,
    TAU,
    auto_mask,
    blur,
    geometric_loss,
    height_prior_loss,
    min_reprojection_mask,
    motion_consistency_loss,
    motion_regularization_loss,
    motion_smoothness_loss,
    motion_sparsity_loss,
    normalize_motion,
    photometric_error,
    photometric_loss,
    road_plane_loss,
    sample_at,
    smoothness_loss,
)
from dacsac_lite.pipeline import PipelineOutput, _frames, gt_residual_overrides, oracle_overrides
from dacsac_lite.valuecheck import is_finite_number

LOSS_KEYS: tuple[str, ...] = ("p", "g", "s", "h", "mr", "ms", "mp", "mc", "rp")  # Eq. 6 subscripts; rp a departure
MOTION_NORMALIZATIONS = ("none", "translation")
MR_GATES = ("none", "photometric")  # loss.mr_gate: which pixels Eq. 5's foreground term acts on
HEIGHT_DEPTHS = ("box", "foreground")  # loss.height_depth: which pixels of a box give L_h its object depth


@dataclass
class LossOptions:
    """Choices inside the losses of `objective` (defaults: the paper's values where it gives them).

    gammas: L_p's (gamma1, gamma2). inconsistency_threshold: None = weight L_p by `1 - D_diff`
    (SC-SfMLearner / Insta-DM code), a float = mask out pixels with D_diff >= it. mask_disoccluded: drop
    the pixels the stage-1 forward warp did not reach from L_p and L_g (Insta-DM's mask). auto_mask:
    Monodepth2's auto-mask in L_p. tau: Eq. 7. csac_*: alpha, beta (Eq. 4), hypotheses per set and the floor
    of |v_h| of `csac_loss` (L_mr).

    Departures from the paper, each off by default (the paper's value):

    - `ssim_window`: SSIM's window in L_p (3, as SC-SfMLearner / Monodepth2);
    - `photometric_blur`: standard deviations (pixels) of extra L_p terms on Gaussian-blurred copies of both
      images (the source blurred, then warped with the same pixel positions); L_p is the mean of the
      full-resolution term and these. A blurred image has gradients over about sigma pixels, so the warp
      feels a misalignment of several pixels instead of one (a longer capture range for object motion);
    - `motion_normalization`: "none" (L_ms and L_mp on the field in depth units) or "translation" (both on
      the field divided by the RMS of the pair's total translation `t + t_res`, Li et al. 2020's
      `normalize_motion_map`: scale-free, in units of the camera's motion);
    - `csac_relative_floor`: Eq. 3's per-axis denominator at least this fraction of |v_h| (`csac.relative_l1`);
    - `csac_attract`: L_mr plus this times `losses.attraction_loss` (each box's foreground pulled to its refined
      vector without Eq. 5's saturation; 0 is the paper's L_mr);
    - `ms_norm`: "l2" (Eq. 7) or "l1": L_ms on the absolute weighted gradient (`losses.motion_smoothness_loss`;
      piecewise-constant fields, one vector per object, cost less than under the square);
    - `mr_gate`: "none" (Eq. 5 on every box pixel) or "photometric": Eq. 5's foreground term only where the
      final warp fits the target better than the ego-motion warp alone (`auto_mask` with the rigid warp as
      the reference): a pixel whose motion the image does not show (the road under a car, a parked car) is
      not pushed up to its box's refined motion;
    - `height_depth`: "box" (L_h's object depth the mean over every box pixel) or "foreground" (over the box's
      Otsu foreground, the nearer pixels: `height_prior_loss(foreground=True)`, Struct2Depth's object mask);
    - `camera_height`: metres from the camera down to the road, the scale of L_rp (`losses.road_plane_loss`,
      key `rp`, weight 0 in the paper's phases): 1.65 for the synthetic camera and KITTI's;
    - `min_reprojection`: L_p per target pixel from its best source only (Monodepth2's minimum reprojection,
      `losses.min_reprojection_mask`, over the pairs that share the target; after `auto_mask`), instead of the
      mean over the pairs: a pixel that one neighbour does not see (a near car leaving the view, an occluded
      road) is scored by the other (2000 phase-1 steps from the reference run's 8000-step weights, held-out
      AbsRel 0.137 against 0.140; with `data.scale_range` [1, 1] 0.128 against 0.134; checkpoint README);
    - `ramp_steps`: {loss key: n}: that term's weight grows linearly from 0 to its value over the first n
      steps of every phase that uses it (`ramped_weights`; Dynamo-Depth ramps its motion terms).
    """

    gammas: list[float] = field(default_factory=lambda: list(PAPER_GAMMAS))
    inconsistency_threshold: float | None = None
    mask_disoccluded: bool = True
    auto_mask: bool = False
    tau: float = TAU
    csac_alpha: float = 30.0
    csac_beta: float = 0.2
    csac_hypotheses: int | None = DEFAULT_NUM_HYPOTHESES
    csac_eps: float = CSAC_EPS
    csac_relative_floor: float = 0.0
    csac_attract: float = 0.0
    ssim_window: int = SSIM_WINDOW
    photometric_blur: list[float] = field(default_factory=list)
    motion_normalization: str = "none"
    ms_norm: str = "l2"
    mr_gate: str = "none"
    height_depth: str = "box"
    camera_height: float = 1.65
    min_reprojection: bool = False
    ramp_steps: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_loss_options(self)

    def csac_options(self) -> dict[str, float | int | None]:
        """The CSAC settings as `csac.csac_loss` keywords (alpha, beta, num_hypotheses, eps, relative_floor)."""
        return {"alpha": self.csac_alpha, "beta": self.csac_beta, "num_hypotheses": self.csac_hypotheses,
                "eps": self.csac_eps, "relative_floor": self.csac_relative_floor}


def check_loss_options(o: LossOptions) -> None:
    """Raise ValueError for options no loss can use."""
    if len(o.gammas) != 2 or not all(is_finite_number(g) and g >= 0 for g in o.gammas) or sum(o.gammas) == 0:
        raise ValueError(f"loss.gammas must be two finite numbers >= 0, not both 0, got {o.gammas}")
    threshold = o.inconsistency_threshold
    if threshold is not None and not (is_finite_number(threshold) and threshold > 0):
        raise ValueError(f"loss.inconsistency_threshold must be null or a positive number, got {threshold}")
    for name in ("tau", "csac_alpha", "csac_beta", "csac_eps"):
        if not (is_finite_number(getattr(o, name)) and getattr(o, name) > 0):
            raise ValueError(f"loss.{name} must be a positive finite number, got {getattr(o, name)!r}")
    if not (is_finite_number(o.csac_relative_floor) and o.csac_relative_floor >= 0):
        raise ValueError(f"loss.csac_relative_floor must be a finite number >= 0, got {o.csac_relative_floor!r}")
    if not (is_finite_number(o.csac_attract) and o.csac_attract >= 0):
        raise ValueError(f"loss.csac_attract must be a finite number >= 0, got {o.csac_attract!r}")
    if not (isinstance(o.ssim_window, int) and o.ssim_window >= 3 and o.ssim_window % 2 == 1):
        raise ValueError(f"loss.ssim_window must be an odd int >= 3, got {o.ssim_window!r}")
    if not all(is_finite_number(b) and b > 0 for b in o.photometric_blur):
        raise ValueError(f"loss.photometric_blur must list positive standard deviations (pixels), got {o.photometric_blur}")
    if o.motion_normalization not in MOTION_NORMALIZATIONS:
        raise ValueError(f"loss.motion_normalization must be one of {MOTION_NORMALIZATIONS}, got {o.motion_normalization!r}")
    if not (is_finite_number(o.camera_height) and o.camera_height > 0):
        raise ValueError(f"loss.camera_height must be a positive finite number (metres), got {o.camera_height!r}")
    if o.mr_gate not in MR_GATES:
        raise ValueError(f"loss.mr_gate must be one of {MR_GATES}, got {o.mr_gate!r}")
    if o.height_depth not in HEIGHT_DEPTHS:
        raise ValueError(f"loss.height_depth must be one of {HEIGHT_DEPTHS}, got {o.height_depth!r}")
    if o.ms_norm not in MS_NORMS:
        raise ValueError(f"loss.ms_norm must be one of {MS_NORMS}, got {o.ms_norm!r}")
    bad = {k: n for k, n in o.ramp_steps.items() if k not in LOSS_KEYS or not isinstance(n, int) or n < 0}
    if bad:
        raise ValueError(f"loss.ramp_steps must map loss keys {LOSS_KEYS} to step counts >= 0, got {bad}")
    if o.csac_hypotheses is not None and not (isinstance(o.csac_hypotheses, int) and o.csac_hypotheses >= 1):
        raise ValueError(f"loss.csac_hypotheses must be null (every vector) or an int >= 1, got {o.csac_hypotheses!r}")


def ramped_weights(weights: Mapping[str, float], ramp_steps: Mapping[str, int], step: int) -> dict[str, float]:
    """The weights at step `step` (0-based) of a phase: `w * min(1, (step + 1) / n)` for the keys ramped over n steps."""
    return {k: w * min(1.0, (step + 1) / ramp_steps[k]) if ramp_steps.get(k, 0) > 0 else w for k, w in weights.items()}


def _check_weights(weights: Mapping[str, float]) -> dict[str, float]:
    unknown = set(weights) - set(LOSS_KEYS)
    if unknown:
        raise ValueError(f"unknown loss weight keys {sorted(unknown)}; keys are {LOSS_KEYS}")
    for k, w in weights.items():
        if not (isinstance(w, (int, float)) and w >= 0 and w == w and w != float("inf")):
            raise ValueError(f"loss weight {k!r} must be a finite number >= 0, got {w!r}")
    return {k: float(w) for k, w in weights.items() if w > 0}


def _frame_boxes(batch: Mapping, frames: list[int]) -> list[torch.Tensor]:
    """batch['boxes'] (B lists of S tensors [N,4]) for the given frames, frame-major -> list of len(frames)*B."""
    if "boxes" not in batch:
        raise KeyError("the batch has no 'boxes' (needed by L_h and L_mr)")
    boxes = batch["boxes"]
    return [boxes[b][s] for s in frames for b in range(len(boxes))]


@torch.no_grad()
def photometric_evidence(
    outputs: PipelineOutput, gammas: tuple[float, float] = PAPER_GAMMAS, window: int = SSIM_WINDOW
) -> torch.Tensor:
    """1 where a pair's final warp fits its target better than the ego-motion warp alone, else 0 -> [P*B,1,H,W].

    The weight of Eq. 5's foreground term with `loss.mr_gate` "photometric" (a departure): Monodepth2's
    `auto_mask` with the rigid warp (`inverse_warp` without the residual, the final warp's resampling) as the
    reference, on the pixels the final warp keeps. Where the residual does not change what the warp sees (a
    textureless road under a car, motion along the viewing ray of a far car, a zero field) it is 0.
    `gammas`, `window`: L_p's settings (`loss.gammas`, `loss.ssim_window`).
    """
    f = outputs.stacked
    sources, targets = [a for a, _ in outputs.pair_keys], [b for _, b in outputs.pair_keys]
    K = outputs.K.repeat(len(sources), 1, 1)
    rigid = inverse_warp(_frames(outputs.images, sources), _frames(outputs.depths, targets), f.T_2_to_1, K).image
    better = auto_mask(_frames(outputs.images, targets), rigid, f.warped_image, gammas, window)
    return (better & f.valid).to(f.residual.dtype)


def objective(
    outputs: PipelineOutput, batch: Mapping, weights: Mapping[str, float], options: LossOptions | None = None
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. 6: `sum_k lambda_k L_k` over the keys p, g, s, h, mr, ms, mp, mc (and rp) -> (total, {key: lambda_k L_k}).

    Terms with weight 0 or absent are not computed (phase 1 computes no motion term). Pair terms are taken
    over all pairs at once: ms and mp are then the mean over pairs, the masked means p, g and mc average
    over the counted pixels of all pairs, mr is normalised by the box pixels of all pairs (CSAC); frame terms
    s and h cover all S frames (h: mean over all their boxes). Averaging, not summing, over pairs only
    rescales the weights (SC-SfMLearner sums its two directions). L_mc pairs each pair with its reverse
    (both must be computed). L_mr and L_ms use frame 2's depth D2, L_mr frame 2's boxes.
    """
    options = options if options is not None else LossOptions()
    weights = _check_weights(weights)
    if not weights:
        raise ValueError("no loss has a positive weight")
    S = outputs.images.shape[1]
    f = outputs.stacked  # every pair's fields, pair-major [P*B,...]
    sources, targets = [a for a, _ in outputs.pair_keys], [b for _, b in outputs.pair_keys]
    I2, D2 = _frames(outputs.images, targets), _frames(outputs.depths, targets)
    valid = f.valid & f.ego_valid if options.mask_disoccluded else f.valid
    residual = f.residual
    gammas = tuple(options.gammas)

    def photometric() -> torch.Tensor:
        mask = valid
        if options.auto_mask:
            mask = mask & auto_mask(I2, _frames(outputs.images, sources), f.warped_image, gammas, options.ssim_window)
        if options.min_reprojection:
            error = photometric_error(I2, f.warped_image, gammas, options.ssim_window)
            mask = min_reprojection_mask(error, mask, targets)
        args = (mask, f.inconsistency, options.inconsistency_threshold, gammas, options.ssim_window)
        terms = [photometric_loss(I2, f.warped_image, *args)]
        for sigma in options.photometric_blur:
            blurred = blur(outputs.images.flatten(0, 1), sigma).view_as(outputs.images)
            warped = sample_at(_frames(blurred, sources), f.pixels)
            terms.append(photometric_loss(_frames(blurred, targets), warped, *args))
        return sum(terms) / len(terms)

    if options.motion_normalization == "none":
        motion_field = residual  # the field L_ms and L_mp see: in depth units, or in units of the total translation
    else:
        motion_field = normalize_motion(residual, f.T_2_to_1[:, :3, 3, None, None] + residual)

    def every_frame() -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """The depths [S*B,1,H,W], K [S*B,3,3] and boxes of all S frames, frame-major (the frame terms h, rp)."""
        return outputs.depths.transpose(0, 1).flatten(0, 1), outputs.K.repeat(S, 1, 1), _frame_boxes(batch, list(range(S)))

    def height() -> torch.Tensor:
        frames, K, boxes = every_frame()
        return height_prior_loss(frames, boxes, K, outputs.height_prior, foreground=options.height_depth == "foreground")

    def road_plane() -> torch.Tensor:
        frames, K, boxes = every_frame()
        return road_plane_loss(frames, K, boxes, options.camera_height)

    def consistency() -> torch.Tensor:
        reverse_residual = torch.cat([outputs.pair(b, a).residual for a, b in outputs.pair_keys])
        mask = f.valid & f.consistent
        return motion_consistency_loss(f.T_2_to_1, residual, f.T_1_to_2, reverse_residual, f.pixels, mask)

    def regularization() -> torch.Tensor:
        fg_weight = photometric_evidence(outputs, gammas, options.ssim_window) if options.mr_gate == "photometric" else None
        return motion_regularization_loss(residual, D2, _frame_boxes(batch, targets), attract=options.csac_attract,
                                          fg_weight=fg_weight, **options.csac_options())

    terms_fn = {
        "p": photometric,
        "g": lambda: geometric_loss(f.computed_depth, f.projected_depth, valid),
        "s": lambda: smoothness_loss(1.0 / outputs.depths.flatten(0, 1), outputs.images.flatten(0, 1)),
        "h": height,
        "mr": regularization,
        "ms": lambda: motion_smoothness_loss(motion_field, D2, options.tau, options.ms_norm),
        "mp": lambda: motion_sparsity_loss(motion_field),
        "mc": consistency,
        "rp": road_plane,
    }
    terms = {k: weights[k] * terms_fn[k]() for k in LOSS_KEYS if k in weights}
    return sum(terms.values()), terms


PROFILE_SCALES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25)


@torch.no_grad()
def objective_profile(
    model: torch.nn.Module, batch: Mapping, weights: Mapping[str, float], options: LossOptions | None = None,
    scales: tuple[float, ...] = PROFILE_SCALES,
) -> dict[float, dict[str, float]]:
    """The weighted terms of Eq. 6 along the line from no object motion to the truth -> {a: {key: lambda_k L_k}}.

    The batch needs the ground truth (`gt_depth`, `gt_pose`, `gt_residual`): depth and camera motion are the
    truth, the residual field of the pairs (s+1, s) is `a` times the true field. An objective that rewards
    the true motion falls from a = 0 to a = 1; one that rises cannot be learned by descent from a near-zero
    field. L_mc is left out (it needs both directions of a pair; the truth is given for one).
    """
    truth = gt_residual_overrides(batch["gt_residual"])
    given = oracle_overrides(batch, ["depth", "pose"])
    weights = {k: w for k, w in weights.items() if k != "mc"}
    profile = {}
    for a in scales:
        out = model(batch, overrides={**given, "residual": {k: a * v for k, v in truth.items()}}, pairs=list(truth))
        profile[a] = {k: float(v) for k, v in objective(out, batch, weights, options)[1].items()}
    return profile
