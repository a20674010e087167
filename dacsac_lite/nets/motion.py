"""MotionNet: shared ResNet18 motion encoder with DAM, ego-motion and residual-motion decoders (§3.2).

Supplement Table "Details of MotionNet":

- encoder M_omega: ResNet18 on 8 channels (I_a, D_a, I_b, D_b), DAM after residual layers 2, 3, 4
  (`dam_position="last"`, the paper's choice), after each of their residual blocks (`"every"`, GCNet
  style, supplement Table "DAM position") or nowhere (`"none"`). The encoder runs in mode "ego" or "res",
  which selects DAM's context block (the encoder weights are shared).
- ego decoder E_phi: 1x1 512->256, 3x3 256->256, 3x3 256->256 (ReLU), 1x1 256->6, spatial mean.
- residual decoder O_psi (Gordon et al. 2019): a 1x1 conv gives a coarse 3-channel field from the
  1/32 feature, then six refinement blocks (1/32, 1/16, 1/8, 1/4, 1/2, full resolution); each
  upsamples the field (bilinear), concatenates the encoder feature of that scale (the last block: the
  8 input channels), runs two conv towers (one 3x3 conv; two 3x3 convs) and adds a 1x1 conv of their
  outputs to the upsampled field.

Input normalisation: images by ImageNet mean/std; depths as inverse depth divided by the mean inverse
depth of the pair (over the valid pixels of D_a and D_b together, so a depth change between the two
frames stays visible). Zero depth (holes of the forward warp) means "unknown" and gives 0, never inf.

Output scale: translations (ego `t` and the residual field) are `0.01 * raw * d_mean`, where `d_mean` is
the inverse of that mean inverse depth, and rotations are `0.01 * raw` radians. The 0.01 factor is
SfMLearner's / SC-SfMLearner's (small initial motions); the factor `d_mean` makes translations
follow the depth scale: scaling both depths by s scales every predicted translation by s.
The residual decoder's seven 1x1 output convs (mofconv) start at 1/100 of PyTorch's default
initialisation, so the initial field is near zero (of order 1e-4 of the mean depth) but every layer
already gets a gradient.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from dacsac_lite.geometry import pose_vec2mat
from dacsac_lite.nets.dam import DAM, check_mode
from dacsac_lite.nets.resnet import NetPreset, ResNetEncoder, check_input, get_preset, normalize_image, scaled_channels
from dacsac_lite.shapes import Dims, check_shape
from dacsac_lite.valuecheck import check_finite, check_values

DAM_POSITIONS = {
    "last": ("layer2.1", "layer3.1", "layer4.1"),
    "every": ("layer2.0", "layer2.1", "layer3.0", "layer3.1", "layer4.0", "layer4.1"),
    "none": (),
}
OUTPUT_SCALE = 0.01
FIELD_INIT_SCALE = 0.01
REFINE_MIN_CHANNELS = 4  # Gordon et al. 2019: each refinement tower has max(4, feature channels) channels

AttentionMaps = dict[str, torch.Tensor]  # DAM attention maps [B,1,h,w] of one call, by encoder block ("layer4.1", ...)


def check_depth_input(name: str, depth: torch.Tensor, dims: Dims) -> None:
    """Depth must be [B,1,H,W] with the image's sizes `dims`, finite and >= 0 (0 = unknown, e.g. a forward-warp hole).

    The value checks run when `check_values()`.
    """
    check_shape(depth, "B,1,H,W", name, dims)
    check_finite(name, depth)
    if check_values() and (depth < 0).any():
        raise ValueError(f"{name} must be >= 0 (0 marks unknown depth)")


def safe_inverse_depth(depth: torch.Tensor) -> torch.Tensor:
    """1 / depth where depth > 0, 0 elsewhere, with finite gradients everywhere: [B,1,H,W] -> [B,1,H,W]."""
    valid = depth > 0
    return torch.where(valid, 1.0 / torch.where(valid, depth, torch.ones_like(depth)), torch.zeros_like(depth))


def normalize_motion_input(
    I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack the 8 input channels and return the pair's depth scale.

    Images [B,3,H,W] in [0,1] are ImageNet-normalised; depths [B,1,H,W] become inverse depth divided by
    the mean inverse depth over the valid pixels of both maps. Returns (x [B,8,H,W], d_mean [B]),
    d_mean = 1 / (that mean), the depth scale that translations are expressed in.
    """
    dims = check_input("I_a", I_a, 3)
    check_input("I_b", I_b, 3, dims)
    check_depth_input("D_a", D_a, dims)
    check_depth_input("D_b", D_b, dims)
    disp = safe_inverse_depth(torch.cat([D_a, D_b], dim=1))  # [B,2,H,W]
    count = (torch.cat([D_a, D_b], dim=1) > 0).flatten(1).sum(1).clamp(min=1)
    mean_disp = (disp.flatten(1).sum(1) / count).clamp(min=1e-6)  # [B]
    disp = disp / mean_disp.view(-1, 1, 1, 1)
    x = torch.cat([normalize_image(I_a), disp[:, :1], normalize_image(I_b), disp[:, 1:]], dim=1)
    return x, 1.0 / mean_disp


def shrink_(conv: nn.Conv2d, factor: float = FIELD_INIT_SCALE) -> None:
    """Scale a freshly initialised conv's weights by `factor` (in place), so its first outputs are near zero."""
    with torch.no_grad():
        conv.weight.mul_(factor)


class EgoDecoder(nn.Module):
    """E_phi: bottleneck feature [B,c,h,w] -> raw 6-vector [B,6] (1x1, 3x3, 3x3 with ReLU, 1x1, spatial mean)."""

    def __init__(self, c_in: int, width_mult: float = 1.0) -> None:
        super().__init__()
        hidden = scaled_channels(256, width_mult)
        self.net = nn.Sequential(
            nn.Conv2d(c_in, hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 6, 1),
        )

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        return self.net(feature).mean(dim=(2, 3))


class RefineBlock(nn.Module):
    """Gordon et al. 2019 `_refine_motion_field`: field [B,F,h,w] + feature [B,c,H,W] -> refined field [B,F,H,W].

    F = 3 (a translation field), or 4 with `motion_mask` (the field and its mask logit).
    """

    def __init__(self, feature_channels: int, min_channels: int = REFINE_MIN_CHANNELS, field_channels: int = 3) -> None:
        super().__init__()
        c_in, c_out = feature_channels + field_channels, max(min_channels, feature_channels)
        self.tower_a = nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.ReLU(inplace=True))
        self.tower_b = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.out = nn.Conv2d(2 * c_out, field_channels, 1, bias=False)
        shrink_(self.out)

    def forward(self, field: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(field, size=feature.shape[-2:], mode="bilinear", align_corners=False)
        x = torch.cat([up, feature], dim=1)
        return up + self.out(torch.cat([self.tower_a(x), self.tower_b(x)], dim=1))


class ResidualDecoder(nn.Module):
    """O_psi: encoder features (input, 1/2, .., 1/32) -> raw residual translation field [B,F,H,W] (F: `RefineBlock`)."""

    def __init__(
        self, input_channels: int, encoder_channels: tuple[int, ...], min_channels: int = REFINE_MIN_CHANNELS,
        field_channels: int = 3,
    ) -> None:
        super().__init__()
        self.coarse = nn.Conv2d(encoder_channels[-1], field_channels, 1, bias=False)  # mofconv_0
        shrink_(self.coarse)
        scales = (input_channels,) + tuple(encoder_channels)  # full, 1/2, 1/4, .., 1/32
        self.refine = nn.ModuleList(RefineBlock(c, min_channels, field_channels) for c in reversed(scales))

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        """features [x (input), f0 (1/2), .., f4 (1/32)] -> [B,F,H,W] at the input's resolution."""
        field = self.coarse(features[-1])
        for block, feature in zip(self.refine, reversed(features)):
            field = block(field, feature)
        return field


class MotionNet(nn.Module):
    """Unified motion network with DAM: `ego(...)` -> T_a_to_b [B,4,4], `residual(...)` -> [B,3,H,W].

    preset "paper" or "lite"; `dam_position` "last" | "every" | "none"; `shared_encoder=False` builds a
    second encoder for the residual mode (the paper's Table 2 ablation; DAM modules, if any, still give
    each mode its own block). `pretrained`: optional torchvision resnet18 checkpoint for the encoder(s).
    `residual_scale`: the factor of the residual field's output (`raw * residual_scale * d_mean`), 0.01 as
    the ego translation by default. `refine_channels`: the least width of the residual decoder's refinement
    towers (Gordon et al.: `max(4, feature channels)`; wider lets the fine blocks draw sharp object edges).
    `motion_mask` (a departure, `model.motion_mask`; off: the paper's O_psi): the decoder refines a fourth
    channel, a mask logit m, and the field is `field * sigmoid(m)` (Dynamo-Depth's motion mask): where the
    object ends is then one sigmoid's edge instead of a 3-vector falling to zero.
    `ego_vector` and `residual` with `with_attention=True` also return the DAM maps of their call (no state is
    kept between calls).
    """

    def __init__(
        self,
        preset: str | NetPreset = "paper",
        dam_position: str = "last",
        shared_encoder: bool = True,
        pretrained: str | Path | None = None,
        residual_scale: float = OUTPUT_SCALE,
        refine_channels: int = REFINE_MIN_CHANNELS,
        motion_mask: bool = False,
    ) -> None:
        super().__init__()
        if not residual_scale > 0:
            raise ValueError(f"residual_scale must be positive, got {residual_scale}")
        if isinstance(refine_channels, bool) or not isinstance(refine_channels, int) or refine_channels < 1:
            raise ValueError(f"refine_channels must be a positive integer, got {refine_channels!r}")
        self.residual_scale = residual_scale
        if dam_position not in DAM_POSITIONS:
            raise ValueError(f"dam_position must be one of {sorted(DAM_POSITIONS)}, got {dam_position!r}")
        self.preset = get_preset(preset)
        self.dam_position = dam_position
        self.shared_encoder = shared_encoder
        mult = self.preset.width_mult
        self.encoder = ResNetEncoder(in_channels=8, width_mult=mult)
        self.res_encoder = None if shared_encoder else ResNetEncoder(in_channels=8, width_mult=mult)
        for encoder in (self.encoder, self.res_encoder):
            if encoder is not None and pretrained is not None:
                encoder.load_torchvision(pretrained, layout="RGBDRGBD")
        channels = self.encoder.channels
        layer_channels = {"layer2": channels[2], "layer3": channels[3], "layer4": channels[4]}
        self.dams = nn.ModuleDict(
            {name.replace(".", "_"): DAM(layer_channels[name.split(".")[0]]) for name in DAM_POSITIONS[dam_position]}
        )
        self.ego_decoder = EgoDecoder(channels[-1], mult)
        self.motion_mask = bool(motion_mask)
        self.residual_decoder = ResidualDecoder(8, channels, refine_channels, 4 if self.motion_mask else 3)

    def encode(self, x: torch.Tensor, mode: str) -> tuple[list[torch.Tensor], AttentionMaps]:
        """M_omega in `mode`: normalised input [B,8,H,W] -> ([x, f0 (1/2), .., f4 (1/32)], DAM(mode) maps)."""
        check_mode(mode)
        encoder = self.encoder if (mode == "ego" or self.res_encoder is None) else self.res_encoder
        maps: AttentionMaps = {}

        def apply_dam(name: str, h: torch.Tensor) -> torch.Tensor:
            key = name.replace(".", "_")
            if key not in self.dams:
                return h
            h, maps[name] = self.dams[key](h, mode)
            return h

        return [x] + encoder(x, block_hook=apply_dam), maps

    def ego_vector(
        self, I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor, with_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, AttentionMaps]:
        """Ego-motion 6-vector [tx,ty,tz,rx,ry,rz] [B,6] of camera a -> b (translation in depth units).

        `with_attention`: (vector, the "ego" DAM maps of the call).
        """
        x, d_mean = normalize_motion_input(I_a, D_a, I_b, D_b)
        features, maps = self.encode(x, "ego")
        raw = self.ego_decoder(features[-1]) * OUTPUT_SCALE
        vector = torch.cat([raw[:, :3] * d_mean.view(-1, 1), raw[:, 3:]], dim=1)
        return (vector, maps) if with_attention else vector

    def ego(self, I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor) -> torch.Tensor:
        """T_a_to_b [B,4,4] (`X_b = T X_a`) from images [B,3,H,W] and depths [B,1,H,W] (§3.1, stage 1)."""
        return pose_vec2mat(self.ego_vector(I_a, D_a, I_b, D_b))

    def residual(
        self, I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor, with_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, AttentionMaps]:
        """Residual translation field T^res [B,3,H,W] on the pixel grid of the inputs (§3.1, stage 2).

        `with_attention`: (field, the "res" DAM maps of the call).
        """
        field, mask, maps = self.residual_parts(I_a, D_a, I_b, D_b)
        if mask is not None:
            field = field * mask
        return (field, maps) if with_attention else field

    def residual_parts(
        self, I_a: torch.Tensor, D_a: torch.Tensor, I_b: torch.Tensor, D_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, AttentionMaps]:
        """The residual field before its mask: (field [B,3,H,W], sigmoid(mask logit) [B,1,H,W] or None, "res" DAM maps).

        `residual` is `field * mask` (or `field` without `motion_mask`); `DacsacModel` with `rigid_boxes`
        uses the two parts apart.
        """
        x, d_mean = normalize_motion_input(I_a, D_a, I_b, D_b)
        features, maps = self.encode(x, "res")
        raw = self.residual_decoder(features)
        field = raw[:, :3] * (self.residual_scale * d_mean.view(-1, 1, 1, 1))
        return field, (torch.sigmoid(raw[:, 3:]) if self.motion_mask else None), maps
