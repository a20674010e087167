"""ResNet18 encoder (He et al. 2016, BasicBlock), written here with torchvision's parameter names.

The parameter names are exactly those of torchvision's `resnet18().state_dict()` (`conv1.weight`,
`bn1.running_mean`, `layer2.0.downsample.0.weight`, ...), without the classifier `fc`, so an
ImageNet checkpoint file saved from torchvision loads with `load_state_dict` (torchvision itself is
never imported, and nothing is downloaded: the checkpoint is a file the user supplies).

Inputs with more than 3 channels (MotionNet stacks I_a, D_a, I_b, D_b = 8 channels) get their
`conv1` filters from the 3-channel checkpoint as Monodepth2 does for stacked frames (tile and
rescale), see `adapt_conv1_weight`.

`width_mult` scales every channel count (64/128/256/512) and keeps the structure: the "lite" preset
(1/4 of the channels) trains on two CPU cores.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn

from dacsac_lite.shapes import Dims, check_shape
from dacsac_lite.valuecheck import check_finite

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESNET18_CHANNELS = (64, 64, 128, 256, 512)  # conv1, layer1, layer2, layer3, layer4
COLOUR_INDEX = {"R": 0, "G": 1, "B": 2}


@dataclass(frozen=True)
class NetPreset:
    """Network size preset: channel multiplier and the default input resolution (height, width)."""

    width_mult: float
    height: int
    width: int


PRESETS: dict[str, NetPreset] = {
    "paper": NetPreset(width_mult=1.0, height=256, width=832),  # KITTI / Cityscapes setting (§4.1)
    "lite": NetPreset(width_mult=0.25, height=64, width=208),  # two CPU cores: 1/4 channels, 1/4 resolution
}


def get_preset(preset: str | NetPreset) -> NetPreset:
    """Look a preset up by name ("paper" or "lite"); a `NetPreset` passes through."""
    if isinstance(preset, NetPreset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[preset]


def scaled_channels(channels: int, width_mult: float) -> int:
    """Channel count `channels * width_mult`, rounded, at least 4."""
    if width_mult <= 0:
        raise ValueError(f"width_mult must be positive, got {width_mult}")
    return max(4, int(round(channels * width_mult)))


def normalize_image(image: torch.Tensor) -> torch.Tensor:
    """ImageNet normalisation `(I - mean) / std` of images in [0,1]: [B,3,H,W] -> [B,3,H,W]."""
    mean = image.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = image.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (image - mean) / std


def check_input(name: str, x: torch.Tensor, channels: int, dims: Dims | None = None) -> Dims:
    """Raise a clear error unless `x` is a finite [B,channels,H,W] tensor (sizes of `dims`) with H, W >= 33 -> dims.

    The encoder halves the resolution five times (ceil), so the 1/32 feature map has
    `ceil(H/32)` rows; the decoders' reflection padding needs at least 2, i.e. H, W >= 33.
    Sizes not divisible by 32 are handled: every decoder upsamples to the size of its skip feature.
    """
    dims = check_shape(x, f"B,{channels},H,W", name, dims)
    if min(dims["H"], dims["W"]) < 33:
        raise ValueError(f"{name} is {dims['H']}x{dims['W']}; the networks need H, W >= 33 (1/32 map >= 2 px)")
    check_finite(name, x)  # values: when check_values()
    return dims


def conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    """3x3 convolution with padding 1 and no bias (ResNet)."""
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """ResNet BasicBlock: relu(bn2(conv2(relu(bn1(conv1(x))))) + shortcut(x)); [B,c_in,H,W] -> [B,c_out,H/s,W/s]."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = conv3x3(c_in, c_out, stride)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(c_out, c_out)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


BlockHook = Callable[[str, torch.Tensor], torch.Tensor]


class ResNetEncoder(nn.Module):
    """ResNet18 without the classifier: [B,C,H,W] -> 5 features at 1/2, 1/4, 1/8, 1/16, 1/32.

    Channels of the features: `self.channels` (64, 64, 128, 256, 512 times `width_mult`).
    `forward(x, block_hook)` calls `block_hook(name, h)` after every residual block (names
    "layer2.1" etc.) and continues with its output: MotionNet attaches DAM there.
    """

    def __init__(self, in_channels: int = 3, width_mult: float = 1.0) -> None:
        super().__init__()
        if in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels}")
        self.in_channels = in_channels
        self.width_mult = width_mult
        self.channels = tuple(scaled_channels(c, width_mult) for c in RESNET18_CHANNELS)
        c0 = self.channels[0]
        self.conv1 = nn.Conv2d(in_channels, c0, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(c0)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(self.channels[0], self.channels[1], stride=1)
        self.layer2 = self._make_layer(self.channels[1], self.channels[2], stride=2)
        self.layer3 = self._make_layer(self.channels[2], self.channels[3], stride=2)
        self.layer4 = self._make_layer(self.channels[3], self.channels[4], stride=2)
        self._init_weights()

    @staticmethod
    def _make_layer(c_in: int, c_out: int, stride: int) -> nn.Sequential:
        """Two BasicBlocks, the first one strided (ResNet18 residual layer)."""
        return nn.Sequential(BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out))

    def _init_weights(self) -> None:
        """Kaiming-normal convolutions, BatchNorm weight 1 and bias 0 (torchvision's initialisation)."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor, block_hook: BlockHook | None = None) -> list[torch.Tensor]:
        """x [B,C,H,W] (already normalised) -> [f0 [B,c0,H/2,W/2], f1 .. f4 (1/4 .. 1/32)]."""
        f0 = self.relu(self.bn1(self.conv1(x)))
        features = [f0]
        h = self.maxpool(f0)
        for layer_name in ("layer1", "layer2", "layer3", "layer4"):
            for i, block in enumerate(getattr(self, layer_name)):
                h = block(h)
                if block_hook is not None:
                    h = block_hook(f"{layer_name}.{i}", h)
            features.append(h)
        return features

    def load_torchvision(self, checkpoint: str | Path | Mapping[str, torch.Tensor], layout: str | None = None) -> None:
        """Load a torchvision `resnet18` state dict (file path or dict); `fc.*` is dropped, conv1 adapted.

        `layout` names the input channels for the conv1 adaptation (see `adapt_conv1_weight`);
        by default "RGB" repeated for 3k channels, "RGBD" repeated for 4k channels.
        """
        if self.width_mult != 1.0:
            raise ValueError(f"ImageNet weights need width_mult=1.0 (this encoder has {self.width_mult})")
        state = dict(read_torchvision_resnet18(checkpoint) if not isinstance(checkpoint, Mapping) else checkpoint)
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        if "conv1.weight" not in state:
            raise KeyError("checkpoint has no 'conv1.weight': not a torchvision resnet18 state dict")
        layout = default_layout(self.in_channels) if layout is None else layout
        state["conv1.weight"] = adapt_conv1_weight(state["conv1.weight"], layout)
        self.load_state_dict(state, strict=True)


def default_layout(in_channels: int) -> str:
    """Default channel layout: "RGB" * k for 3k channels, "RGBD" * k for 4k (8 -> "RGBDRGBD" = I_a, D_a, I_b, D_b)."""
    if in_channels % 3 == 0:
        return "RGB" * (in_channels // 3)
    if in_channels % 4 == 0:
        return "RGBD" * (in_channels // 4)
    raise ValueError(f"no default channel layout for {in_channels} channels; pass layout= (letters R, G, B, D)")


def adapt_conv1_weight(weight: torch.Tensor, layout: str) -> torch.Tensor:
    """Monodepth2-style tile-and-rescale of ImageNet conv1 filters [c,3,k,k] to len(layout) channels.

    Channel i takes the pretrained filter of its colour (`layout[i]` in "RGB"); a depth channel "D"
    takes the mean of the three colour filters (a grey-level filter). Every filter is then multiplied by
    `3 / len(layout)`, so an input whose channels all carry the same grey image gives the same conv1
    response as the 3-channel network (Monodepth2 divides by the number of stacked frames: 3/6 = 1/2).
    """
    check_shape(weight, "C,3,KH,KW", "conv1 weight")
    if not layout or any(ch not in "RGBD" for ch in layout):
        raise ValueError(f"layout must be a non-empty string of R, G, B, D letters, got {layout!r}")
    grey = weight.mean(dim=1, keepdim=True)
    columns = [grey if ch == "D" else weight[:, COLOUR_INDEX[ch] : COLOUR_INDEX[ch] + 1] for ch in layout]
    return torch.cat(columns, dim=1) * (3.0 / len(layout))


def read_torchvision_resnet18(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a torchvision resnet18 checkpoint file safely (`torch.load(weights_only=True)`): name -> tensor."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ResNet18 checkpoint not found: {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path} does not hold a state dict (a mapping of parameter names to tensors)")
    return dict(state)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters (elements) of a module."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
