"""The paper's two-stage projection (§3.1, Fig. 2) for a snippet, and its objective (Eq. 6).

For a pair of frames (I1, I2) (I1 the source, I2 the target of the final inverse warp):

1. DepthNet on every frame: D1, D2.
2. Stage 1: `T_1_to_2 = ego(I1, D1, I2, D2)`; forward warp (Eq. 1) of (I1, D1) into frame 2 gives the
   ego-warped image and depth (I_hat_ego, D_hat_ego) and the mask of pixels it reached.
3. Stage 2: the residual (object) translation field on frame 2's grid,
   `T_res = residual(I_hat_ego, D_hat_ego, I2, D2)` (DAM in "res" mode); zero while the residual branch is off
   (phase 1, §3.4).
4. `T_2_to_1 = ego(I2, D2, I1, D1)`, the reversed input (the paper's footnote). By default
   (`inverse_consistent_ego`, a departure) the two calls are combined into one motion and its exact
   inverse: `T_1_to_2 = vec2mat((v_12 - v_21) / 2)`, `T_2_to_1 = T_1_to_2^-1` (`inverse_consistent_poses`).
5. Final inverse warp (Eq. 2): `X_1 = R_21 X_2 + t_21 + T_res(p)`, I1 sampled there gives I_hat_tot_2; with D1
   sampled too, the computed / projected depths of L_g and the geometric inconsistency map.

A snippet of S frames (target `S // 2`) gives by default the pairs (neighbour, target) and (target, neighbour)
for every neighbour: both directions, as SC-SfMLearner. Every network runs once per call on all pairs stacked
along the batch (DepthNet on all S frames; `ego` on every ordered pair that some pair needs, each used twice:
as T_1_to_2 of one pair and T_2_to_1 of its reverse). The results stay stacked: `PipelineOutput.stacked` holds
each field once for all P pairs, pair-major [P*B,...], and `PipelineOutput.pair(i1, i2)` gives one pair's view
(`PairOutput`, slices of the stacked tensors).

Ground-truth overrides (`overrides=` of `DacsacModel.forward`) replace a part with the truth so a chapter can
isolate the others: `"depth"` [B,S,1,H,W] (strictly positive), `"pose"` [B,S,4,4] camera-to-world
(`T_a_to_b = inv(P_b) @ P_a`), `"residual"` a dict `{(i1, i2): [B,3,H,W]}` for every pair computed
(`gt_residual_overrides` turns the dataset's `gt_residual` into it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields

import torch
import torch.nn as nn

from dacsac_lite.csac import CSACResult, csac_loss
from dacsac_lite.box_search import GEOMETRIC_WEIGHT, SEARCH_MARGIN, search_z
from dacsac_lite.csac_kernels import BoxPixels, box_pixels, owned_rows
from dacsac_lite.data.boxes import boxes_to_mask
from dacsac_lite.geometry import forward_warp, inverse_warp, invert_pose, pose_vec2mat
from dacsac_lite.losses import INCONSISTENCY_THRESHOLD, geometric_inconsistency, inconsistency_mask
from dacsac_lite.nets import DepthNet, MotionNet
from dacsac_lite.nets.motion import AttentionMaps
from dacsac_lite.shapes import check_shape
from dacsac_lite.valuecheck import check_finite, internal, is_finite_number

OVERRIDE_KEYS = ("depth", "pose", "residual")
DEFAULT_HEIGHT_PRIOR = 1.5  # metres: a typical car height, Struct2Depth's object class
DEFAULT_SPLAT_UPSCALE = 2  # stage-1 forward warp: 2x2 samples per pixel close magnification holes
CSAC_SEED = 0  # `segment` draws CSAC's hypotheses from a generator with this seed: the same inputs, the same inliers

Pair = tuple[int, int]  # (i1, i2): indices in the snippet of the source I1 and the target I2


def default_pairs(num_frames: int) -> list[Pair]:
    """(neighbour, target) and (target, neighbour) for every neighbour of the middle frame `num_frames // 2`."""
    if num_frames < 2:
        raise ValueError(f"a snippet needs at least 2 frames, got {num_frames}")
    target = num_frames // 2
    pairs = []
    for n in range(num_frames):
        if n != target:
            pairs += [(n, target), (target, n)]
    return pairs


def gt_residual_overrides(gt_residual: torch.Tensor) -> dict[Pair, torch.Tensor]:
    """Dataset `gt_residual` [B,S-1,3,H,W] (frame s -> s+1) -> residual overrides `{(s + 1, s): [B,3,H,W]}`.

    `gt_residual[:, s]` is `X_{s+1} - T_{s->s+1} X_s` on frame s's grid: the residual of the pair whose final
    inverse warp has target I2 = s and source I1 = s + 1.
    """
    check_shape(gt_residual, "B,N,3,H,W", "gt_residual")  # N = S - 1 pairs
    return {(s + 1, s): gt_residual[:, s] for s in range(gt_residual.shape[1])}


def oracle_overrides(batch: Mapping, keys: Sequence[str]) -> dict[str, torch.Tensor]:
    """Ground truth of the batch as overrides: "depth" from `gt_depth`, "pose" from `gt_pose` (the oracle ladder)."""
    sources = {"depth": "gt_depth", "pose": "gt_pose"}
    unknown = set(keys) - set(sources)
    if unknown:
        raise ValueError(f"unknown oracle keys {sorted(unknown)}; known: {sorted(sources)}")
    missing = [sources[k] for k in keys if sources[k] not in batch]
    if missing:
        raise KeyError(f"the oracle needs {missing} in the batch (data with ground truth, e.g. the synthetic world)")
    return {k: batch[sources[k]] for k in keys}


@dataclass(frozen=True)
class PairFields:
    """The intermediates of pairs (I1, I2) on frame 2's grid: N = B for one pair, P*B for P pairs (pair-major)."""

    T_1_to_2: torch.Tensor  # [N,4,4] stage-1 ego-motion, ego(I1, D1, I2, D2)
    T_2_to_1: torch.Tensor  # [N,4,4] ego(I2, D2, I1, D1), used by the final inverse warp
    ego_image: torch.Tensor  # [N,3,H,W] I_hat_ego_2 (Eq. 1), 0 in holes
    ego_depth: torch.Tensor  # [N,1,H,W] D_hat_ego_2, 0 in holes
    ego_valid: torch.Tensor  # [N,1,H,W] bool: some point of frame 1 landed here (not disoccluded)
    residual: torch.Tensor  # [N,3,H,W] T_res on frame 2's grid (zero with the residual branch off)
    warped_image: torch.Tensor  # [N,3,H,W] I_hat_tot_2 (Eq. 2)
    valid: torch.Tensor  # [N,1,H,W] bool: the final warp lands in frame 1, in front of the camera
    pixels: torch.Tensor  # [N,2,H,W] (u, v) in frame 1 of every pixel of frame 2
    computed_depth: torch.Tensor  # [N,1,H,W] z of the moved points of frame 2 in camera 1
    projected_depth: torch.Tensor  # [N,1,H,W] D1 sampled at `pixels`
    inconsistency: torch.Tensor  # [N,1,H,W] D_diff = |computed - projected| / (computed + projected)
    consistent: torch.Tensor  # [N,1,H,W] bool: D_diff < the model's inconsistency threshold


@dataclass(frozen=True)
class PairOutput(PairFields):
    """One pair (I1 = frame `source`, I2 = frame `target`) of a `PipelineOutput`: its fields [B,...] are views of the
    pair's rows of the stacked tensors (no copies; frozen, since a field set here would not reach the stack)."""

    source: int
    target: int
    attention: dict[str, AttentionMaps]
    # DAM maps [B,1,h,w] by encoder block: "ego" of the call ego(I1, D1, I2, D2), "res" of stage 2 ({} if not run)


@dataclass
class PipelineOutput:
    """One forward pass over a snippet: depths of every frame, and every field of the P pairs stored once.

    `stacked` holds the fields of all pairs pair-major along the batch, [P*B,...]: pair i (`pair_keys[i]`) is
    rows `i*B:(i+1)*B`, the layout the objective takes its losses over; `attention` its DAM maps likewise.
    `pair(source, target)` and `pairs` give `PairOutput` views of those rows.
    """

    images: torch.Tensor  # [B,S,3,H,W]
    depths: torch.Tensor  # [B,S,1,H,W]
    K: torch.Tensor  # [B,3,3]
    pair_keys: list[Pair]  # (source, target) of the P pairs, in the order computed
    stacked: PairFields  # N = P*B
    attention: dict[str, AttentionMaps]  # {"ego": {block: [P*B,1,h,w]}, "res": {...}}, {} for a mode not run
    residual_enabled: bool
    height_prior: torch.Tensor  # scalar, the model's object height prior (L_h)

    @property
    def pairs(self) -> list[PairOutput]:
        """Views of the P pairs, in the order computed."""
        return [self._view(i) for i in range(len(self.pair_keys))]

    def pair(self, source: int, target: int) -> PairOutput:
        """The view of the pair with I1 = frame `source` and I2 = frame `target`."""
        if (source, target) not in self.pair_keys:
            raise KeyError(f"no pair ({source}, {target}); computed: {self.pair_keys}")
        return self._view(self.pair_keys.index((source, target)))

    def _view(self, i: int) -> PairOutput:
        """Pair i: rows i*B:(i+1)*B of every stacked tensor and map (slices, no copies)."""
        B = self.images.shape[0]
        rows = slice(i * B, (i + 1) * B)
        tensors = {f.name: getattr(self.stacked, f.name)[rows] for f in fields(PairFields)}
        attention = {mode: {block: m[rows] for block, m in maps.items()} for mode, maps in self.attention.items()}
        source, target = self.pair_keys[i]
        return PairOutput(**tensors, source=source, target=target, attention=attention)


def _check_batch(batch: Mapping) -> tuple[int, int, int, int]:
    """batch needs images [B,S,3,H,W] (S >= 2) and K [B,3,3] (values: when `check_values()`); returns (B, S, H, W)."""
    for key in ("images", "K"):
        if key not in batch:
            raise KeyError(f"batch has no {key!r} (keys: {sorted(batch)})")
    dims = check_shape(batch["images"], "B,S,3,H,W", "batch['images']")
    check_shape(batch["K"], "B,3,3", "batch['K']", dims)
    check_finite("batch['images']", batch["images"])
    return dims["B"], dims["S"], dims["H"], dims["W"]


def _check_override(name: str, x: torch.Tensor, shape: tuple[int, ...]) -> None:
    """An override must be a tensor of `shape` (sizes), finite (always checked: a user's tensor)."""
    check_shape(x, shape, f"override {name!r}")
    if not torch.isfinite(x).all():
        raise ValueError(f"override {name!r} contains NaN or inf")


def _check_pairs(pairs: Sequence[Pair], S: int) -> list[Pair]:
    pairs = [tuple(p) for p in pairs]
    if not pairs:
        raise ValueError("pairs must not be empty")
    for a, b in pairs:
        if not (0 <= a < S and 0 <= b < S) or a == b:
            raise ValueError(f"pair ({a}, {b}) is not two different frames of a {S}-frame snippet")
    if len(set(pairs)) != len(pairs):
        raise ValueError(f"pairs contain duplicates: {pairs}")
    return pairs


def _frames(x: torch.Tensor, index: list[int]) -> torch.Tensor:
    """Frames `index` of x [B,S,...], concatenated frame-major along the batch -> [len(index)*B,...]."""
    return torch.cat([x[:, i] for i in index])


def _regroup(maps: AttentionMaps, calls: list[Pair], pairs: list[Pair]) -> AttentionMaps:
    """Maps stacked over the `calls` along the batch [len(calls)*B,...] -> stacked over `pairs` [len(pairs)*B,...]."""
    order = [calls.index(p) for p in pairs]
    return {name: torch.cat([m.chunk(len(calls))[i] for i in order]) for name, m in maps.items()}


def inverse_consistent_poses(vectors: Mapping[Pair, torch.Tensor]) -> dict[Pair, torch.Tensor]:
    """One motion per frame pair from both ego calls: `T_ab = vec2mat((v_ab - v_ba) / 2)`, `T_ba = T_ab^-1`.

    vectors: {(a, b): [B,6] pose vector of `ego(I_a, D_a, I_b, D_b)`}, holding both orders of each pair
    -> {(a, b): [B,4,4]}, `a < b` in the formula (frame indices: the earlier frame first), so a pair's motion
    does not depend on the order the pairs are listed in. A departure from the paper (whose footnote runs the two calls independently):
    on the synthetic world the independent calls settle, early in phase 1, on the same forward motion for
    both orders -- half the warps then go the wrong way and the residual branch later tries to absorb it.
    With the antisymmetric combination the part of the output that ignores the frame order moves
    nothing, so the network can only learn a motion and its inverse.
    """
    poses = {}
    for a, b in map(sorted, vectors):  # the earlier frame's order carries vec2mat, whatever order the pairs came in
        if (a, b) not in poses:
            T = pose_vec2mat(0.5 * (vectors[(a, b)] - vectors[(b, a)]))
            poses[(a, b)], poses[(b, a)] = T, invert_pose(T)
    return poses


BOX_OWNERS = ("size", "depth")  # model.box_owner: the rule that gives a pixel in several boxes to one of them
RIGID_EPS = 1e-8  # least mask weight of a box in `rigid_box_field`'s mean (a box whose mask is ~0 everywhere)


def check_box_options(
    rigid_boxes: bool, box_search: bool, box_owner: str, search_mask: bool,
    search_weight: float = GEOMETRIC_WEIGHT, search_margin: float = SEARCH_MARGIN,
) -> None:
    """Raise ValueError for box options no model can run (`DacsacModel`'s and a config's `model.*`)."""
    got = f"got rigid_boxes={rigid_boxes}, box_search={box_search}, box_owner={box_owner!r}, search_mask={search_mask}"
    for name, value in (("search_weight", search_weight), ("search_margin", search_margin)):
        if not (is_finite_number(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if (search_weight, search_margin) != (GEOMETRIC_WEIGHT, SEARCH_MARGIN) and not box_search:
        raise ValueError(f"search_weight and search_margin set the box search's cost: they need box_search=True; {got}")
    if search_margin != SEARCH_MARGIN and not search_mask:
        raise ValueError(f"search_margin decides the search's mask: it needs search_mask=True; {got}")
    if box_owner not in BOX_OWNERS:
        raise ValueError(f"box_owner must be one of {BOX_OWNERS}, got {box_owner!r}")
    if box_search and not rigid_boxes:
        raise ValueError(f"box_search searches one vector per box: it needs rigid_boxes=True; {got}")
    if search_mask and not box_search:
        raise ValueError(f"search_mask takes the mask from the box search: it needs box_search=True; {got}")
    if box_owner != "size" and not rigid_boxes:
        raise ValueError(f"box_owner decides which box moves a pixel: it needs rigid_boxes=True; {got}")


def rigid_box_field(
    field: torch.Tensor, weight: torch.Tensor | None, boxes: list[torch.Tensor],
    refine: Callable[[torch.Tensor, BoxPixels, torch.Tensor], tuple[torch.Tensor, torch.Tensor | None]] | None = None,
    depth: torch.Tensor | None = None,
) -> torch.Tensor:
    """One translation per detection box (Insta-DM's rigid object motion): field [B,3,H,W] -> [B,3,H,W].

    `weight` [B,1,H,W] in [0,1] (MotionNet's motion mask; None = 1): each box pixel belongs to one box, the
    largest box over it (the nearer object occludes the farther, smaller one); box k's translation is the
    weighted mean `v_k = sum_p w_p f_p / sum_p w_p` of the field over the pixels it owns, and each of them moves
    by `w_p v_k`; pixels outside every box do not move. `refine(v [K,3], px, own) -> (v [K,3], w [Q] or None)`
    replaces the box vectors before they are spread, and the weights of the owned rows when w is given
    (`model.box_search`, `model.search_mask`; px: `box_pixels`, own: `owned_rows`, Q = own.sum()). `boxes`: B tensors
    [N,4] (DESIGN §2), clipped as in CSAC (a box outside the image moves nothing). NaN or inf in `field` or
    `weight` raises ValueError (when `check_values()`).

    >>> field = torch.zeros(1, 3, 2, 4)
    >>> field[0, 2, :, 1] = 1.0  # a box over columns 0-1: its mean motion along z is 0.5
    >>> rigid_box_field(field, None, [torch.tensor([[0.0, 0.0, 2.0, 2.0]])])[0, 2].tolist()
    [[0.5, 0.5, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]]
    """
    B, _, H, W = field.shape
    weight = torch.ones_like(field[:, :1]) if weight is None else weight
    check_shape(weight, "B,1,H,W", "weight", {"B": B, "H": H, "W": W})
    check_finite("field", field)
    check_finite("weight", weight)
    px = box_pixels(boxes, H, W, field.device)
    K = len(px.count)
    if depth is not None:
        check_shape(depth, "B,1,H,W", "depth", {"B": B, "H": H, "W": W})
    own = owned_rows(px, B * H * W, None if depth is None else depth.reshape(-1)[px.pixel])  # [P]
    f = field.permute(0, 2, 3, 1).reshape(-1, 3)[px.pixel]  # [P,3]
    w = weight.reshape(-1)[px.pixel]  # [P]
    w_own = w * own  # a box's mean runs over the pixels it owns (an occluded part belongs to the occluder)
    total = field.new_zeros(K, 3).index_add(0, px.box, w_own[:, None] * f)
    v = total / field.new_zeros(K).index_add(0, px.box, w_own).clamp_min(RIGID_EPS)[:, None]  # [K,3]
    w_spread = w[own]
    if refine is not None:
        v, refined = refine(v, px, own)
        w_spread = w_spread if refined is None else refined.to(w.dtype)
    out = field.new_zeros(B * H * W, 3).index_put((px.pixel[own],), w_spread[:, None] * v[px.box[own]])
    return out.view(B, H, W, 3).permute(0, 3, 1, 2) + 0.0 * field  # + 0 x field: a graph even without boxes


@contextmanager
def evaluating(model: nn.Module) -> Iterator[nn.Module]:
    """`model` with every submodule in eval mode inside the block; each gets its own mode back after it."""
    modes = {m: m.training for m in model.modules()}
    model.eval()
    try:
        yield model
    finally:
        for m, mode in modes.items():
            m.train(mode)


def segment(residual: torch.Tensor, depth: torch.Tensor, boxes: list[torch.Tensor], **csac_options) -> CSACResult:
    """Algorithm 1 on residual [B,3,H,W], depth [B,1,H,W] inside boxes (list of B [N,4]), hypotheses seeded `CSAC_SEED`.

    `csac_options`: the keywords of `csac.csac_loss` (alpha, beta, num_hypotheses, eps, relative_floor).
    The inlier map (`.inlier_map`, thresholded by `csac.motion_segmentation`) is the §4.4 segmentation.
    """
    generator = torch.Generator(residual.device).manual_seed(CSAC_SEED)
    return csac_loss(residual, depth, boxes, generator=generator, **csac_options)


class DacsacModel(nn.Module):
    """DepthNet + MotionNet and the two-stage forward of §3.1 (see the module docstring).

    `height_prior`: initial object height H_obj of L_h in depth units (metres on metric data); a learnable
    parameter when `learn_height_prior` (Struct2Depth and Insta-DM learn it; Insta-DM with 0.1 x the depth
    learning rate), a fixed buffer otherwise. `splat_upscale`: sub-pixel samples per side of the stage-1
    forward warp. `inconsistency_threshold`: D_diff below which a pixel counts as consistent (`consistent`).
    `inverse_consistent_ego` (default True; a departure from the paper, see `_poses`): the two calls
    `ego(I1, D1, I2, D2)` and `ego(I2, D2, I1, D1)` are combined into one motion and its exact inverse;
    False runs them independently, as the paper's footnote does. `residual_in_boxes` (default False, the
    paper's dense field; a departure when True): the predicted residual field is zero outside the target's
    detection boxes (`batch["boxes"]`, the prior CSAC already takes), so no motion is spent on static pixels.
    `rigid_boxes` (default False; a departure when True): one translation per box, `rigid_box_field` of the
    network's field and motion mask (Insta-DM's per-object rigid motion; zero outside the boxes too);
    `box_search` (default False; a departure) finds each box's motion along the optical axis by a search
    in the forward pass (`box_search.search_z`). `box_owner` (with `rigid_boxes`): which box a pixel in
    several boxes moves with, "size" (the largest) or "depth" (the one whose foreground depth is nearest the
    pixel's, `csac_kernels.owned_rows`). `search_mask` (with `box_search`; a departure): the box pixels' mask
    is the search's per-pixel verdict, 0 or 1, not the network's. `search_weight`, `search_margin` (with
    `box_search`): the search's cost w_g x D_diff + L1 and the margin of its mask (`box_search.search_z`).
    """

    def __init__(
        self,
        depth_net: DepthNet | None = None,
        motion_net: MotionNet | None = None,
        preset: str = "paper",
        height_prior: float = DEFAULT_HEIGHT_PRIOR,
        learn_height_prior: bool = True,
        splat_upscale: int = DEFAULT_SPLAT_UPSCALE,
        inconsistency_threshold: float = INCONSISTENCY_THRESHOLD,
        inverse_consistent_ego: bool = True,
        residual_in_boxes: bool = False,
        rigid_boxes: bool = False,
        box_search: bool = False,
        box_owner: str = "size",
        search_mask: bool = False,
        search_weight: float = GEOMETRIC_WEIGHT,
        search_margin: float = SEARCH_MARGIN,
    ) -> None:
        super().__init__()
        if not height_prior > 0:
            raise ValueError(f"height_prior must be positive, got {height_prior}")
        check_box_options(rigid_boxes, box_search, box_owner, search_mask, search_weight, search_margin)
        self.depth_net = depth_net if depth_net is not None else DepthNet(preset=preset)
        self.motion_net = motion_net if motion_net is not None else MotionNet(preset=preset)
        prior = torch.tensor(float(height_prior))
        if learn_height_prior:
            self.height_prior = nn.Parameter(prior)
        else:
            self.register_buffer("height_prior", prior)
        self.splat_upscale = splat_upscale
        self.inconsistency_threshold = inconsistency_threshold
        self.inverse_consistent_ego = inverse_consistent_ego
        self.residual_in_boxes = residual_in_boxes
        self.rigid_boxes = rigid_boxes
        self.box_search = box_search
        self.box_owner = box_owner
        self.search_mask = search_mask
        self.search_weight = search_weight
        self.search_margin = search_margin

    def forward(
        self,
        batch: Mapping,
        residual_enabled: bool = True,
        overrides: Mapping | None = None,
        pairs: Sequence[Pair] | None = None,
    ) -> PipelineOutput:
        """§3.1 for every pair of the snippet: batch with images [B,S,3,H,W] and K [B,3,3] -> PipelineOutput.

        `residual_enabled=False` (phase 1): the residual branch is not run and T_res = 0, so the final warp
        is the rigid inverse warp. `overrides`: ground truth for "depth", "pose", "residual" (module
        docstring). `pairs`: list of (i1, i2), default `default_pairs(S)`.
        """
        B, S, H, W = _check_batch(batch)
        with internal():  # the calls below check shapes only (overrides: also values), see dacsac_lite.valuecheck
            return self._forward(batch, residual_enabled, overrides, pairs, (B, S, H, W))

    def _forward(
        self, batch: Mapping, residual_enabled: bool, overrides: Mapping | None, pairs: Sequence[Pair] | None,
        size: tuple[int, int, int, int],
    ) -> PipelineOutput:
        """The body of `forward` on a checked batch of `size` (B, S, H, W)."""
        B, S, H, W = size
        images, K = batch["images"], batch["K"]
        overrides = dict(overrides or {})
        unknown = set(overrides) - set(OVERRIDE_KEYS)
        if unknown:
            raise ValueError(f"unknown override keys {sorted(unknown)}; known: {OVERRIDE_KEYS}")
        pairs = _check_pairs(default_pairs(S) if pairs is None else pairs, S)
        P = len(pairs)

        depths = self._depths(images, overrides.get("depth"))
        poses, ego_maps = self._poses(images, depths, pairs, overrides.get("pose"))
        src, tgt = [a for a, _ in pairs], [b for _, b in pairs]
        I1, D1, I2, D2 = _frames(images, src), _frames(depths, src), _frames(images, tgt), _frames(depths, tgt)
        T_12 = torch.cat([poses[(a, b)] for a, b in pairs])
        T_21 = torch.cat([poses[(b, a)] for a, b in pairs])
        KP = K.repeat(P, 1, 1)

        ego = forward_warp(I1, D1, T_12, KP, upscale=self.splat_upscale)  # stage 1, Eq. 1
        boxes = None
        if (self.residual_in_boxes or self.rigid_boxes) and residual_enabled and "residual" not in overrides:
            if "boxes" not in batch:
                raise KeyError("this model's residual field lives in the boxes (residual_in_boxes, rigid_boxes): "
                               "give batch['boxes']")
            boxes = [batch["boxes"][b][t] for t in tgt for b in range(B)]
        search = (I1, D1, T_21, KP, ego.valid) if self.box_search else None
        residual, res_maps = self._residual(ego.image, ego.depth, I2, D2, pairs, residual_enabled, overrides, B, boxes,
                                            search)
        final = inverse_warp(I1, D2, T_21, KP, residual=residual, src_depth=D1)  # Eq. 2
        inconsistency = geometric_inconsistency(final.computed_depth, final.projected_depth)
        consistent = inconsistency_mask(inconsistency, self.inconsistency_threshold)

        stacked = PairFields(
            T_1_to_2=T_12,
            T_2_to_1=T_21,
            ego_image=ego.image,
            ego_depth=ego.depth,
            ego_valid=ego.valid,
            residual=residual,
            warped_image=final.image,
            valid=final.valid,
            pixels=final.pixels,
            computed_depth=final.computed_depth,
            projected_depth=final.projected_depth,
            inconsistency=inconsistency,
            consistent=consistent,
        )
        attention = {"ego": ego_maps, "res": res_maps}
        return PipelineOutput(images, depths, K, pairs, stacked, attention, residual_enabled, self.height_prior)

    def _depths(self, images: torch.Tensor, override: torch.Tensor | None) -> torch.Tensor:
        """DepthNet on all B*S frames at once, or the override -> [B,S,1,H,W]."""
        B, S, _, H, W = images.shape
        if override is not None:
            _check_override("depth", override, (B, S, 1, H, W))
            if (override <= 0).any():
                raise ValueError("override 'depth' must be strictly positive (fill unknown depth first)")
            return override
        return self.depth_net(images.flatten(0, 1)).view(B, S, 1, H, W)

    def _poses(
        self, images: torch.Tensor, depths: torch.Tensor, pairs: list[Pair], override: torch.Tensor | None
    ) -> tuple[dict[Pair, torch.Tensor], AttentionMaps]:
        """T_a_to_b [B,4,4] for every ordered pair (a, b) the pairs need, and the ego DAM maps of the calls
        ego(I1, D1, I2, D2) of the pairs, stacked [P*B,1,h,w] ({} for a pose override)."""
        B, S = images.shape[:2]
        ordered = list(dict.fromkeys([p for a, b in pairs for p in ((a, b), (b, a))]))
        if override is not None:
            _check_override("pose", override, (B, S, 4, 4))
            return {(a, b): invert_pose(override[:, b]) @ override[:, a] for a, b in ordered}, {}
        a_idx, b_idx = [a for a, _ in ordered], [b for _, b in ordered]
        I_a, D_a = _frames(images, a_idx), _frames(depths, a_idx)
        vectors, maps = self.motion_net.ego_vector(I_a, D_a, _frames(images, b_idx), _frames(depths, b_idx),
                                                   with_attention=True)
        return self._ego_poses(dict(zip(ordered, vectors.chunk(len(ordered))))), _regroup(maps, ordered, pairs)

    def _ego_poses(self, vectors: dict[Pair, torch.Tensor]) -> dict[Pair, torch.Tensor]:
        """{(a, b): [B,6] ego vector} holding both orders of each pair -> {(a, b): T_a_to_b [B,4,4]}."""
        if not self.inverse_consistent_ego:
            return {p: pose_vec2mat(v) for p, v in vectors.items()}
        return inverse_consistent_poses(vectors)

    def ego_motion(self, I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor) -> torch.Tensor:
        """The model's camera motion T_a_to_b [B,4,4] (§3.2) from images [B,3,H,W] and depths [B,1,H,W], a earlier than b.

        Both decoder calls, `ego(a, b)` and `ego(b, a)`, combined as the forward pass combines them
        (`inverse_consistent_poses`: `vec2mat((v_ab - v_ba) / 2)`, whose inverse is the motion b -> a; or the
        first call alone when `inverse_consistent_ego` is off).
        """
        if not self.inverse_consistent_ego:  # the other order would be computed for nothing
            return pose_vec2mat(self.motion_net.ego_vector(I_a, D_a, I_b, D_b))
        vectors = self.motion_net.ego_vector(torch.cat([I_a, I_b]), torch.cat([D_a, D_b]), torch.cat([I_b, I_a]),
                                             torch.cat([D_b, D_a]))
        ab, ba = vectors.chunk(2)
        return inverse_consistent_poses({(0, 1): ab, (1, 0): ba})[(0, 1)]

    def _residual(
        self,
        ego_image: torch.Tensor,
        ego_depth: torch.Tensor,
        I2: torch.Tensor,
        D2: torch.Tensor,
        pairs: list[Pair],
        enabled: bool,
        overrides: dict,
        B: int,
        boxes: list[torch.Tensor] | None = None,
        search: tuple[torch.Tensor, ...] | None = None,
    ) -> tuple[torch.Tensor, AttentionMaps]:
        """Stage 2: T_res [P*B,3,H,W] from (I_hat_ego, D_hat_ego, I2, D2), zero when off, or the override;
        and the res DAM maps of the call [P*B,1,h,w] ({} when the network did not run). `boxes` (the targets'
        boxes, pair-major P*B): the network's field is kept in them (`residual_in_boxes`) or made one motion
        per box (`rigid_boxes`). `search`: (I1, D1, T_21, K, stage-1 valid) of the pairs for `box_search`."""
        H, W = I2.shape[-2:]
        if "residual" in overrides:
            if not enabled:
                raise ValueError("a residual override needs residual_enabled=True")
            given = overrides["residual"]
            missing = [p for p in pairs if p not in given]
            if missing:
                raise ValueError(f"the residual override has no field for pairs {missing}")
            for p in pairs:
                _check_override(f"residual[{p}]", given[p], (B, 3, H, W))
            return torch.cat([given[p] for p in pairs]), {}
        if not enabled:
            return I2.new_zeros(I2.shape[0], 3, H, W), {}
        if self.rigid_boxes:
            field, mask, maps = self.motion_net.residual_parts(ego_image, ego_depth, I2, D2)
            refine = None
            if search is not None:
                I1, D1, T_21, K, keep = search

                def refine(v: torch.Tensor, px: BoxPixels, own: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
                    """The box vectors [K,3] with the searched v_z; the search's mask [Q] with `search_mask`."""
                    found = search_z(v, px, own, I1, D1, I2, D2, T_21, K, keep, with_mask=self.search_mask,
                                     geometric_weight=self.search_weight, margin=self.search_margin)
                    return torch.cat([v[:, :2], found.z[:, None]], dim=1), found.moving

            owner_depth = D2 if self.box_owner == "depth" else None
            return rigid_box_field(field, mask, boxes, refine=refine, depth=owner_depth), maps
        residual, maps = self.motion_net.residual(ego_image, ego_depth, I2, D2, with_attention=True)
        if self.residual_in_boxes:
            residual = residual * boxes_to_mask(boxes, H, W)
        return residual, maps
