"""Pictures used by every chapter: depth, optical flow, 3D motion fields, masks, attention, boxes.

The `*_to_rgb` functions take one image's tensor or array (no batch dimension) and return a numpy
RGB image `[H,W,3]` float in [0,1]; the `show_*` and `draw_*` functions draw into a matplotlib axes.
"""

from __future__ import annotations

import matplotlib
import matplotlib.colors as mcolors
import matplotlib.patches as mpatches
from matplotlib.cm import ScalarMappable
import numpy as np
import torch
import torch.nn.functional as F

def _array(x, name: str) -> np.ndarray:
    """Tensor or array -> float64 numpy array (NaN rejected)."""
    a = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)
    if np.isnan(a).any():
        raise ValueError(f"{name} contains NaN")
    return a


def _map(x, name: str) -> np.ndarray:
    """A single-channel map [H,W] or [1,H,W] -> [H,W]."""
    a = _array(x, name)
    if a.ndim == 3 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"{name} must be [H,W] or [1,H,W], got {list(a.shape)}")
    return a


def to_rgb(image) -> np.ndarray:
    """An image [3,H,W] (torch layout) or [H,W,3] -> numpy [H,W,3] in [0,1]."""
    a = _array(image, "image")
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[2] != 3:
        a = a.transpose(1, 2, 0)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image must be [3,H,W] or [H,W,3], got {list(a.shape)}")
    return np.clip(a, 0.0, 1.0)


def scalar_to_rgb(x, vmin: float | None = None, vmax: float | None = None, cmap: str = "inferno") -> np.ndarray:
    """A scalar map [H,W] through a matplotlib colour map, clipped to [vmin, vmax] (default: its range)."""
    a = _map(x, "map")
    vmin = float(a.min()) if vmin is None else vmin
    vmax = float(a.max()) if vmax is None else vmax
    t = np.clip((a - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    return matplotlib.colormaps[cmap](t)[..., :3]


def depth_range(depth, percentile: float = 95.0) -> tuple[float, float]:
    """Colour range of a depth map in inverse depth: (0, `percentile` of 1/depth), as Monodepth2 shows it."""
    d = _map(depth, "depth")
    inv = 1.0 / d[d > 0]
    if inv.size == 0:
        raise ValueError("depth has no positive value")
    return 0.0, float(np.percentile(inv, percentile))


def depth_to_rgb(depth, vmax: float | None = None, cmap: str = "magma") -> np.ndarray:
    """Depth [H,W] -> RGB of inverse depth (near = bright) in a perceptually uniform map; 0 = unknown is black.

    `vmax` is the inverse depth (1/m) at the top of the colour map (default: the 95th percentile).
    """
    d = _map(depth, "depth")
    vmax = depth_range(d)[1] if vmax is None else vmax
    rgb = scalar_to_rgb(np.where(d > 0, 1.0 / np.maximum(d, 1e-12), 0.0), 0.0, vmax, cmap)
    rgb[d <= 0] = 0.0
    return rgb


def _hsv_field(angle: np.ndarray, magnitude: np.ndarray, scale: float | None, zero: str) -> np.ndarray:
    """Hue = direction angle (radians), magnitude / scale as saturation (zero = white) or value (zero = black)."""
    scale = float(magnitude.max()) if scale is None else scale
    m = np.clip(magnitude / max(scale, 1e-12), 0.0, 1.0)
    hue = np.mod(angle / (2 * np.pi), 1.0)
    one = np.ones_like(m)
    hsv = np.stack([hue, m, one] if zero == "white" else [hue, one, m], -1)
    return mcolors.hsv_to_rgb(hsv)


def flow_to_rgb(flow, max_flow: float | None = None) -> np.ndarray:
    """Optical flow [2,H,W] (du, dv) -> RGB: hue = direction, saturation = |flow| / max_flow (white = still)."""
    f = _array(flow, "flow")
    if f.ndim != 3 or f.shape[0] != 2:
        raise ValueError(f"flow must be [2,H,W], got {list(f.shape)}")
    return _hsv_field(np.arctan2(f[1], f[0]), np.hypot(f[0], f[1]), max_flow, zero="white")


_PLANES = {"xz": (0, 2), "xy": (0, 1)}


def motion_to_rgb(motion, plane: str = "xz", max_norm: float | None = None) -> np.ndarray:
    """3D motion field [3,H,W] -> RGB as in the paper's figures: hue = direction in the x-z (or x-y) plane,
    value = |motion| / max_norm (black = no motion)."""
    m = _array(motion, "motion")
    if m.ndim != 3 or m.shape[0] != 3:
        raise ValueError(f"motion must be [3,H,W], got {list(m.shape)}")
    if plane not in _PLANES:
        raise ValueError(f"plane must be one of {sorted(_PLANES)}, got {plane!r}")
    a, b = _PLANES[plane]
    return _hsv_field(np.arctan2(m[b], m[a]), np.linalg.norm(m, axis=0), max_norm, zero="black")


def color_wheel(size: int = 64, kind: str = "flow") -> np.ndarray:
    """The key of `flow_to_rgb` (kind "flow") or `motion_to_rgb` (kind "motion"): [size,size,3], centre = 0."""
    if kind not in ("flow", "motion"):
        raise ValueError(f"kind must be 'flow' or 'motion', got {kind!r}")
    c = np.linspace(-1.0, 1.0, size)
    x, y = np.meshgrid(c, c)
    field = np.stack([x, y])
    rgb = flow_to_rgb(field, 1.0) if kind == "flow" else motion_to_rgb(np.stack([x, np.zeros_like(x), y]), "xz", 1.0)
    rgb[np.hypot(x, y) > 1.0] = 1.0
    return rgb


def overlay_mask(image, mask, color=(1.0, 0.1, 0.1), alpha: float = 0.6) -> np.ndarray:
    """Blend `color` into the image where `mask` [H,W] is set; a soft mask in [0,1] (e.g. inlier scores)
    blends by its value."""
    rgb = to_rgb(image)
    m = np.clip(_map(mask, "mask"), 0.0, 1.0)
    if m.shape != rgb.shape[:2]:
        raise ValueError(f"mask {list(m.shape)} and image {list(rgb.shape[:2])} differ in size")
    w = alpha * m[..., None]
    return (1 - w) * rgb + w * np.asarray(color, dtype=np.float64)


def instance_to_rgb(instance, image=None, alpha: float = 0.6) -> np.ndarray:
    """Instance ids [H,W] (0 = background) -> one colour per id, over `image` when given (else over black)."""
    ids = _map(instance, "instance").astype(np.int64)
    palette = matplotlib.colormaps["tab20"](np.arange(20))[:, :3]
    colours = palette[(ids - 1) % 20]
    base = np.zeros(ids.shape + (3,)) if image is None else to_rgb(image)
    if base.shape[:2] != ids.shape:
        raise ValueError(f"instance {list(ids.shape)} and image {list(base.shape[:2])} differ in size")
    w = np.where(ids > 0, alpha if image is not None else 1.0, 0.0)[..., None]
    return (1 - w) * base + w * colours


def overlay_attention(
    image, attention, alpha: float = 0.5, cmap: str = "viridis", vmin: float | None = None, vmax: float | None = None
) -> np.ndarray:
    """Attention map [h,w] (any size, e.g. a feature grid) upsampled bilinearly to the image and blended over
    it in `cmap`, from `vmin` to `vmax` (default: the upsampled map's range; pass the grid's range to match
    an `add_colorbar`)."""
    rgb = to_rgb(image)
    a = torch.from_numpy(_map(attention, "attention"))[None, None]
    a = F.interpolate(a, size=rgb.shape[:2], mode="bilinear", align_corners=True)[0, 0].numpy()
    vmin = float(a.min()) if vmin is None else vmin
    vmax = float(a.max()) if vmax is None else vmax
    heat = scalar_to_rgb(a, vmin, vmax if vmax > vmin else vmin + 1.0, cmap)
    return (1 - alpha) * rgb + alpha * heat


def overlay_colormap(color=(1.0, 0.1, 0.1), alpha: float = 0.6, base: float = 0.5) -> mcolors.Colormap:
    """The colours `overlay_mask` gives a mid-grey pixel for mask values 0..1: the key of an overlay."""
    w = alpha * np.linspace(0.0, 1.0, 256)[:, None]
    return mcolors.ListedColormap((1 - w) * base + w * np.asarray(color, dtype=np.float64))


def draw_boxes(ax, boxes, color: str = "lime", labels: list[str] | None = None, linewidth: float = 1.5) -> None:
    """Draw boxes [N,4] (x1, y1, x2, y2), half-open in pixels, on an axes showing the image.

    Pixel u covers [u - 0.5, u + 0.5] on the axes, so the box outline runs from x1 - 0.5 to x2 - 0.5.
    """
    b = _array(boxes, "boxes").reshape(-1, 4) if np.size(boxes) else np.zeros((0, 4))
    if labels is not None and len(labels) != len(b):
        raise ValueError(f"{len(labels)} labels for {len(b)} boxes")
    for i, (x1, y1, x2, y2) in enumerate(b):
        corner, size = (x1 - 0.5, y1 - 0.5), (x2 - x1, y2 - y1)
        ax.add_patch(mpatches.Rectangle(corner, *size, fill=False, edgecolor=color, linewidth=linewidth))
        if labels is not None:
            ax.text(x1 - 0.5, y1 - 1.5, labels[i], color=color, fontsize=9, va="bottom")


def show_image(ax, rgb, title: str | None = None) -> None:
    """imshow an RGB image ([3,H,W] or [H,W,3]) without ticks, with a title."""
    ax.imshow(to_rgb(rgb), interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=10)


def add_colorbar(ax, cmap, vmin: float, vmax: float, label: str | None = None, ticks=None, ticklabels=None):
    """A colour bar from `vmin` to `vmax`, as tall as the image on `ax` and just right of it; returns it.

    It is an inset of `ax`, so it keeps the panel's size and follows its aspect (a bar made with
    `fig.colorbar(..., ax=ax)` runs the height of the whole grid cell instead).
    """
    cmap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    width = max(0.02, 0.08 * min(ax.get_data_ratio(), 0.75))  # about 8% of the image height, in axes widths
    cax = ax.inset_axes([1.0 + 0.6 * width, 0.0, width, 1.0])
    bar = ax.figure.colorbar(ScalarMappable(norm=mcolors.Normalize(vmin, vmax), cmap=cmap), cax=cax)
    if ticks is not None:
        bar.set_ticks(ticks)
    if ticklabels is not None:
        bar.set_ticklabels(ticklabels)
    if label:
        bar.set_label(label, fontsize=9)
    bar.ax.tick_params(labelsize=8)
    return bar


def show_map(
    ax,
    x,
    title: str | None = None,
    cmap: str = "inferno",
    vmin: float | None = None,
    vmax: float | None = None,
    label: str | None = None,
) -> None:
    """imshow a scalar map with a colour bar labelled `label` (e.g. a photometric error)."""
    a = _map(x, "map")
    vmin = float(a.min()) if vmin is None else vmin
    vmax = float(a.max()) if vmax is None else vmax
    ax.imshow(a, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=10)
    add_colorbar(ax, cmap, vmin, vmax, label)


def show_attention(ax, image, attention, title: str | None = None, alpha: float = 0.55, cmap: str = "viridis") -> None:
    """A spatial softmax attention [h,w] (sums to 1) over the image (`overlay_attention`), with a colour bar in
    multiples of the uniform attention 1/(h w): above 1 = looked at more than an average position."""
    a = _map(attention, "attention")
    a = a * a.size
    lo, hi = float(a.min()), float(a.max())
    hi = hi if hi > lo else lo + 1.0
    show_image(ax, overlay_attention(image, a, alpha, cmap, lo, hi), title)
    add_colorbar(ax, cmap, lo, hi, "attention / uniform")


_METRES = [f * 10.0**e for e in range(-1, 2) for f in (1, 2, 5)] + [100.0]  # 0.1, 0.2, 0.5, 1, ..., 100 m


def depth_ticks(vmax: float, min_gap: float = 0.12) -> list[float]:
    """Depths (m) to mark on an inverse-depth colour bar from 0 to `vmax` (1/m): the 1-2-5 series from
    0.1 to 100 m, near to far, each at least `min_gap` of the bar below the last one kept (far depths crowd
    near 1/depth = 0)."""
    if not vmax > 0:
        raise ValueError(f"vmax must be positive, got {vmax}")
    kept: list[float] = []
    for m in _METRES:
        if 1.0 / m <= vmax and (not kept or 1.0 / kept[-1] - 1.0 / m >= min_gap * vmax):
            kept.append(m)
    return kept


def show_depth(
    ax, depth, title: str | None = None, vmax: float | None = None, colorbar: bool = True, cmap: str = "magma",
    unit: str = "m",
) -> None:
    """Depth as `depth_to_rgb`, with a colour bar whose ticks read in `unit` (`depth_ticks`; metres by default,
    the network's own units for a monocular depth that was not scaled)."""
    d = _map(depth, "depth")
    vmax = depth_range(d)[1] if vmax is None else vmax
    show_image(ax, depth_to_rgb(d, vmax, cmap), title)
    if colorbar:
        metres = depth_ticks(vmax)
        add_colorbar(ax, cmap, 0.0, vmax, f"depth ({unit})", [1.0 / m for m in metres], [f"{m:g}" for m in metres])


def draw_motion_key(ax, plane: str = "xz", max_norm: float | None = None, unit: str = "m") -> None:
    """The `motion_to_rgb` colour wheel as a small key right of the image on `ax`: hue = direction in `plane`
    (right = +x, down = +z or +y), black centre = no motion, rim = `max_norm` (written above it when given)."""
    if plane not in _PLANES:
        raise ValueError(f"plane must be one of {sorted(_PLANES)}, got {plane!r}")
    ratio = ax.get_data_ratio()  # image height / width
    height = min(0.9, 0.36 / ratio)  # a square of 90% of a wide image's height, at most 36% of its width
    key = ax.inset_axes([1.0 + 0.05 * ratio, 0.5 - height / 2, height * ratio, height])
    key.imshow(color_wheel(64, "motion"), interpolation="bilinear")
    key.set_axis_off()
    key.text(66, 32, "+" + plane[0], fontsize=8, ha="left", va="center")
    key.text(32, 66, "+" + plane[1], fontsize=8, ha="center", va="top")
    if max_norm is not None:
        key.text(32, -3, f"max {max_norm:.2g} {unit}", fontsize=8, ha="center", va="bottom")


def show_motion(
    ax, motion, title: str | None = None, plane: str = "xz", max_norm: float | None = None, key: bool = True,
    unit: str = "m",
) -> float:
    """A 3D motion field as `motion_to_rgb`, with its colour key (`draw_motion_key`) unless `key` is False.

    `max_norm` (in `unit`) is the norm at full colour, by default the field's largest; returns the one used.
    """
    rgb = motion_to_rgb(motion, plane, max_norm)  # checks the field; its default scale is the largest norm
    scale = float(np.linalg.norm(_array(motion, "motion"), axis=0).max()) if max_norm is None else max_norm
    show_image(ax, rgb, title)
    if key:
        draw_motion_key(ax, plane, scale, unit)
    return scale
