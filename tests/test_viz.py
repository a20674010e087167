"""Pictures: colour conventions checked on hand-made inputs."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from dacsac_lite import viz


def test_to_rgb_accepts_both_layouts():
    chw = torch.rand(3, 4, 5)
    assert np.allclose(viz.to_rgb(chw), chw.permute(1, 2, 0).numpy())
    assert viz.to_rgb(np.zeros((4, 5, 3))).shape == (4, 5, 3)
    with pytest.raises(ValueError, match="image must be"):
        viz.to_rgb(torch.rand(2, 4, 5))
    with pytest.raises(ValueError, match="NaN"):
        viz.to_rgb(torch.full((3, 2, 2), float("nan")))


def test_scalar_to_rgb_ends_of_the_map():
    x = np.array([[0.0, 1.0, 2.0]])
    rgb = viz.scalar_to_rgb(x, 0.0, 2.0, "viridis")
    cmap = matplotlib.colormaps["viridis"]
    assert np.allclose(rgb[0, 0], cmap(0.0)[:3]) and np.allclose(rgb[0, 2], cmap(1.0)[:3])


def test_depth_is_shown_as_inverse_depth():
    depth = torch.tensor([[[1.0, 2.0, 4.0, 0.0]]])  # [1,H,W], 0 = unknown
    rgb = viz.depth_to_rgb(depth, vmax=1.0)
    cmap = matplotlib.colormaps["magma"]
    assert np.allclose(rgb[0, 0], cmap(1.0)[:3])  # 1/1 m = vmax: top of the map
    assert np.allclose(rgb[0, 1], cmap(0.5)[:3])  # 1/2 m: middle
    assert np.allclose(rgb[0, 3], 0.0)  # unknown: black
    lum = rgb[0, :3].sum(1)
    assert lum[0] > lum[1] > lum[2]  # near is bright
    assert viz.depth_range(np.array([[1.0, 2.0]]), percentile=100) == (0.0, 1.0)
    with pytest.raises(ValueError, match="no positive"):
        viz.depth_range(np.zeros((2, 2)))


def test_flow_colours():
    flow = torch.zeros(2, 1, 3)
    flow[0, 0, 1] = 2.0  # right, at max: hue 0 = red
    flow[1, 0, 2] = 2.0  # down (+v), at max: hue 1/4
    rgb = viz.flow_to_rgb(flow, max_flow=2.0)
    assert np.allclose(rgb[0, 0], 1.0)  # no flow: white
    assert np.allclose(rgb[0, 1], [1.0, 0.0, 0.0])
    assert np.allclose(rgb[0, 2], [0.5, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"flow must be \[2,H,W\]"):
        viz.flow_to_rgb(torch.zeros(3, 2, 2))


def test_motion_colours_as_in_the_paper():
    m = torch.zeros(3, 1, 4)
    m[0, 0, 1] = 1.0  # +x at max: red, full value
    m[2, 0, 2] = 1.0  # +z at max: hue 1/4 in the x-z plane
    m[0, 0, 3] = 0.5  # +x at half: value 0.5
    rgb = viz.motion_to_rgb(m, "xz", max_norm=1.0)
    assert np.allclose(rgb[0, 0], 0.0)  # no motion: black
    assert np.allclose(rgb[0, 1], [1.0, 0.0, 0.0])
    assert np.allclose(rgb[0, 2], [0.5, 1.0, 0.0])
    assert np.allclose(rgb[0, 3], [0.5, 0.0, 0.0])
    down = torch.zeros(3, 1, 1)
    down[1] = 1.0  # +y at max: hue 1/4 in the x-y plane
    assert np.allclose(viz.motion_to_rgb(down, "xy", max_norm=1.0)[0, 0], [0.5, 1.0, 0.0])
    with pytest.raises(ValueError, match="plane"):
        viz.motion_to_rgb(m, "yz")


def test_color_wheel_keys():
    wheel = viz.color_wheel(33, "motion")
    assert wheel.shape == (33, 33, 3)
    assert np.allclose(wheel[16, 16], 0.0)  # motion: centre black
    assert np.allclose(viz.color_wheel(33, "flow")[16, 16], 1.0)  # flow: centre white
    assert np.allclose(wheel[0, 0], 1.0)  # outside the disc: white


def test_overlay_mask_blends_only_inside():
    image = torch.zeros(3, 2, 2)
    mask = torch.tensor([[1.0, 0.0], [0.5, 0.0]])
    out = viz.overlay_mask(image, mask, color=(1.0, 0.0, 0.0), alpha=0.5)
    assert np.allclose(out[0, 0], [0.5, 0.0, 0.0])
    assert np.allclose(out[1, 0], [0.25, 0.0, 0.0])  # soft mask: blends by its value
    assert np.allclose(out[:, 1], 0.0)
    with pytest.raises(ValueError, match="differ in size"):
        viz.overlay_mask(image, torch.ones(3, 3))


def test_instance_colours():
    ids = torch.tensor([[0, 1, 2, 1]])
    out = viz.instance_to_rgb(ids)
    assert np.allclose(out[0, 0], 0.0)
    assert np.allclose(out[0, 1], out[0, 3]) and not np.allclose(out[0, 1], out[0, 2])
    over = viz.instance_to_rgb(ids, image=torch.ones(3, 1, 4), alpha=0.5)
    assert np.allclose(over[0, 0], 1.0)


def test_attention_overlay_upsamples_to_the_image():
    image = torch.zeros(3, 8, 8)
    attention = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    out = viz.overlay_attention(image, attention, alpha=1.0, cmap="viridis")
    cmap = matplotlib.colormaps["viridis"]
    assert out.shape == (8, 8, 3)
    assert np.allclose(out[7, 7], cmap(1.0)[:3]) and np.allclose(out[0, 0], cmap(0.0)[:3])


def test_attention_overlay_takes_a_fixed_range():
    flat = torch.full((2, 2), 0.5)
    out = viz.overlay_attention(torch.zeros(3, 2, 2), flat, alpha=1.0, vmin=0.0, vmax=1.0)
    assert np.allclose(out, matplotlib.colormaps["viridis"](0.5)[:3])  # viridis is the default map


def test_attention_colour_bar_counts_in_uniform_attention():
    fig = Figure()
    ax = fig.subplots()
    viz.show_attention(ax, torch.zeros(3, 4, 4), torch.tensor([[0.1, 0.2], [0.3, 0.4]]), "ego")
    (bar,) = ax.child_axes
    assert np.allclose(bar.get_ylim(), (0.4, 1.6)) and bar.get_ylabel() == "attention / uniform"  # 4 positions
    assert np.allclose(ax.images[0].get_array()[3, 3], 0.55 * np.array(matplotlib.colormaps["viridis"](1.0)[:3]))


def test_draw_boxes_uses_half_open_pixels():
    fig = Figure()
    ax = fig.subplots()
    viz.show_image(ax, torch.zeros(3, 10, 10), "boxes")
    viz.draw_boxes(ax, torch.tensor([[2.0, 3.0, 5.0, 7.0]]), labels=["car"])
    (rect,) = ax.patches
    assert rect.get_xy() == (1.5, 2.5) and rect.get_width() == 3.0 and rect.get_height() == 4.0
    assert ax.get_title() == "boxes" and ax.texts[0].get_text() == "car"
    viz.draw_boxes(ax, torch.zeros(0, 4))  # no boxes: nothing drawn
    assert len(ax.patches) == 1
    with pytest.raises(ValueError, match="labels"):
        viz.draw_boxes(ax, torch.zeros(1, 4), labels=[])


def test_depth_colour_bar_reads_in_metres():
    fig = Figure()
    ax = fig.subplots()
    viz.show_depth(ax, torch.tensor([[[2.0, 10.0], [50.0, 100.0]]]), "depth", vmax=0.5)
    (bar,) = ax.child_axes
    labels = [t.get_text() for t in bar.get_yticklabels()]
    # 1-2-5 series at 1/m <= 0.5, each >= 0.12 * 0.5 = 0.06 (1/m) below the last kept: 20 m (0.1 - 0.05) and
    # 100 m (0.02 - 0.01) would crowd their neighbours
    assert labels == ["2", "5", "10", "50"] and bar.get_ylabel() == "depth (m)"
    assert np.allclose(bar.get_yticks(), [0.5, 0.2, 0.1, 0.02])
    assert viz.depth_ticks(0.08) == [20.0, 50.0, 100.0]  # gaps 0.03 and 0.01 >= 0.0096; the series ends at 100 m
    assert viz.depth_ticks(5.0)[0] == 0.2  # monocular scale: depths below 1
    with pytest.raises(ValueError, match="positive"):
        viz.depth_ticks(0.0)


def test_colour_bar_is_as_tall_as_the_image():
    fig = Figure(figsize=(6, 2))
    ax = fig.subplots()
    viz.show_image(ax, torch.zeros(3, 10, 40))
    bar = viz.add_colorbar(ax, "viridis", 0.0, 2.0, "metres")
    fig.canvas.draw()
    image, box = ax.get_window_extent(), bar.ax.get_window_extent()
    assert np.isclose(box.height, image.height) and np.isclose(box.y0, image.y0) and box.x0 > image.x1
    assert bar.ax.get_ylabel() == "metres" and bar.ax.get_ylim() == (0.0, 2.0)


def test_overlay_colormap_is_the_key_of_overlay_mask():
    cmap = viz.overlay_colormap((1.0, 0.0, 0.0), alpha=0.5)
    grey = torch.full((3, 1, 2), 0.5)
    blended = viz.overlay_mask(grey, torch.tensor([[0.0, 1.0]]), color=(1.0, 0.0, 0.0), alpha=0.5)
    assert np.allclose(cmap(0.0)[:3], blended[0, 0]) and np.allclose(cmap(1.0)[:3], [0.75, 0.25, 0.25])
    assert np.allclose(cmap(1.0)[:3], blended[0, 1])


def test_show_motion_scales_to_the_field_and_adds_its_key():
    m = torch.zeros(3, 4, 8)
    m[0, 1, 2] = 0.5  # +x, the largest norm: full red
    m[2, 2, 3] = 0.25  # +z at half the largest: half value
    fig = Figure()
    ax = fig.subplots()
    assert viz.show_motion(ax, m, "residual") == 0.5
    shown = ax.images[0].get_array()
    assert np.allclose(shown[1, 2], [1.0, 0.0, 0.0]) and np.allclose(shown[2, 3], [0.25, 0.5, 0.0])
    (key,) = ax.child_axes
    assert sorted(t.get_text() for t in key.texts) == ["+x", "+z", "max 0.5 m"]
    assert viz.show_motion(fig.subplots(), m, max_norm=1.0, key=False) == 1.0
    with pytest.raises(ValueError, match="plane"):
        viz.draw_motion_key(ax, "yz")


def test_show_map_labels_its_colour_bar():
    fig = Figure()
    ax = fig.subplots()
    viz.show_map(ax, np.eye(3), "error", vmin=0, vmax=1, label="abs error")
    assert ax.child_axes[0].get_ylabel() == "abs error" and ax.get_title() == "error"
    with pytest.raises(ValueError, match=r"\[H,W\]"):
        viz.show_map(ax, np.zeros((2, 2, 2)))
