"""Odometry metrics (dacsac_lite.eval.odometry): pose files, snippet ATE, KITTI devkit t_err / r_err."""

import math

import numpy as np
import pytest

from dacsac_lite.eval import odometry as od


def _rot(axis, angle):
    """Rodrigues rotation [3,3] about a unit axis."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    Kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def _straight(n, spacing=1.0):
    """Camera driving along +z (forward), identity orientation, `spacing` metres per frame: [n,4,4]."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = spacing * np.arange(n)
    return poses


def _curve(n):
    """A planar drive, 1 m per frame, turning 0.3 degrees per frame (yaw about the camera's y axis)."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(1, n):
        step = np.eye(4)
        step[:3, :3] = _rot([0, 1, 0], math.radians(0.3))
        step[2, 3] = 1.0
        poses[i] = poses[i - 1] @ step
    return poses


def _similarity(poses, R0, s, t0):
    """The same trajectory seen in another world frame and scale: [R0 R_i, s R0 t_i + t0]."""
    out = poses.copy()
    out[:, :3, :3] = R0 @ poses[:, :3, :3]
    out[:, :3, 3] = s * poses[:, :3, 3] @ R0.T + t0
    return out


def test_pose_file_round_trip(tmp_path):
    poses = _similarity(_curve(7), _rot([1, 2, 3], 0.7), 1.0, np.array([1.0, -2.0, 3.0]))
    od.write_pose_file(tmp_path / "p.txt", poses)
    assert len((tmp_path / "p.txt").read_text().splitlines()) == 7
    np.testing.assert_allclose(od.read_pose_file(tmp_path / "p.txt"), poses, atol=1e-12)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="12 numbers"):
        od.read_pose_file(tmp_path / "bad.txt")
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        od.read_pose_file(tmp_path / "nope.txt")
    poses[3, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"poses for .*q\.txt contains NaN or inf"):
        od.write_pose_file(tmp_path / "q.txt", poses)
    with pytest.raises(ValueError, match=r"must be \[N,4,4\], got \[7, 3, 4\]"):
        od.write_pose_file(tmp_path / "q.txt", poses[:, :3])
    assert not (tmp_path / "q.txt").exists()


def test_chain_relative_poses_hand_case():
    # Forward 1 m per frame: X_{i+1} = X_i - (0, 0, 1), so T_{i->i+1} is a translation by (0, 0, -1).
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 2, 3] = -1.0
    poses = od.chain_relative_poses(T)
    np.testing.assert_allclose(poses[:, :3, 3], [[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3]])
    np.testing.assert_allclose(od.relative_poses(poses), T, atol=1e-12)
    curve = _curve(6)
    np.testing.assert_allclose(od.chain_relative_poses(od.relative_poses(curve)), curve, atol=1e-12)


def test_snippet_ate_hand_case():
    k = np.arange(5)[:, None]
    gt = k * np.array([0.0, 0.0, 1.0])
    pred = k * np.array([1.0, 0.0, 1.0])  # 45 degrees off
    # scale = sum(k^2) / sum(2 k^2) = 1/2; errors k (0.5, 0, -0.5); sum of squares = 30 * 0.5 = 15
    assert od.snippet_ate(gt, pred) == pytest.approx(math.sqrt(15) / 5)  # SfMLearner divides by n, not sqrt(n)
    assert od.snippet_ate(gt, 2.5 * gt) == pytest.approx(0.0, abs=1e-12)  # the per-snippet scale removes scale


def test_ate_over_trajectory():
    gt = _straight(6)
    pred = gt.copy()
    pred[:, 0, 3] = np.arange(6)  # drifts sideways as fast as it moves forward
    r = od.ate(gt, pred)
    assert r["num_snippets"] == 2  # 6 frames -> windows starting at 0 and 1
    assert r["mean"] == pytest.approx(math.sqrt(15) / 5) and r["std"] == pytest.approx(0.0, abs=1e-12)
    curve = _curve(12)
    assert od.ate(curve, _similarity(curve, _rot([1, 1, 0], 0.4), 3.0, np.ones(3)))["mean"] == pytest.approx(0, abs=1e-9)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 3))
    R, s, t = _rot([0.3, -1, 2], 1.1), 2.5, np.array([1.0, 2.0, -3.0])
    R_est, t_est, s_est = od.umeyama(x, s * x @ R.T + t)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    assert s_est == pytest.approx(s)


def test_last_frame_rule_is_strict():
    dist = np.array([0.0, 1.0, 2.0, 3.0])
    assert od.last_frame_from_segment_length(dist, 0, 2.0) == 3  # dist must exceed 0 + 2, not equal it
    assert od.last_frame_from_segment_length(dist, 0, 3.0) == -1
    assert od.last_frame_from_segment_length(dist, 1, 1.5) == 3


def test_segment_selection_on_straight_1km():
    gt = _straight(1001)  # 1000 m, one frame per metre
    rows = od.segment_errors(gt, gt)
    # length L ends at first + L + 1, so starts 0, 10, ... <= 999 - L: 90, 80, 70, 60, 50, 40, 30, 20 segments
    counts = {L: int((rows[:, 1] == L).sum()) for L in od.KITTI_LENGTHS}
    assert counts == {100: 90, 200: 80, 300: 70, 400: 60, 500: 50, 600: 40, 700: 30, 800: 20}
    assert len(rows) == 440
    assert rows[rows[:, 1] == 100, 0].max() == 890 and rows[rows[:, 1] == 800, 0].max() == 190
    assert set(np.unique(rows[:, 0]) % 10) == {0}
    assert len(od.segment_errors(gt, gt, step=1)) == sum(1000 - L for L in od.KITTI_LENGTHS)  # 4400


def test_scaled_rotated_trajectory_7dof_vs_6dof():
    gt = _curve(400)
    pred = _similarity(gt, _rot([1, -2, 0.5], 0.8), 3.0, np.array([5.0, -1.0, 2.0]))
    e7 = od.kitti_odometry_errors(gt, pred, align="7dof")
    # the devkit's acos((trace - 1) / 2) resolves angles near 0 only to ~1e-7 rad: 1e-4 deg/100 m is zero here
    assert e7["t_err"] == pytest.approx(0.0, abs=1e-8) and e7["r_err"] == pytest.approx(0.0, abs=1e-4)
    e6 = od.kitti_odometry_errors(gt, pred, align="6dof")
    assert e6["t_err"] > 50.0  # the scale 3 is left: every segment is 3x too long
    assert e6["r_err"] == pytest.approx(0.0, abs=1e-4)  # relative rotations do not see the world frame
    assert od.kitti_odometry_errors(gt, pred, align="scale")["t_err"] > 1.0  # positions not rotated first


def test_scale_error_value_on_straight_1km():
    gt = _straight(1001)
    pred = _similarity(gt, _rot([0, 1, 0], 0.5), 3.0, np.array([1.0, 2.0, 3.0]))
    # 6-DoF leaves scale 3: a segment of length L spans L + 1 m, error 2 (L + 1); t_err = mean(2 (L + 1) / L)
    per_length = {100: 90, 200: 80, 300: 70, 400: 60, 500: 50, 600: 40, 700: 30, 800: 20}
    expected = 100 * (2 + 2 / 440 * sum(c / L for L, c in per_length.items()))  # 200.8718 %
    e6 = od.kitti_odometry_errors(gt, pred, align="6dof")
    assert e6["t_err"] == pytest.approx(expected) and e6["num_segments"] == 440
    assert od.kitti_odometry_errors(gt, pred, align=None)["t_err"] == pytest.approx(expected)
    assert od.kitti_odometry_errors(gt, pred, align="7dof")["t_err"] == pytest.approx(0.0, abs=1e-8)


def test_rotation_drift_value():
    gt = _straight(1001)
    pred = gt.copy()
    eps = 1e-3
    pred[:, :3, :3] = np.stack([_rot([0, 0, 1], eps * i) for i in range(1001)])  # roll drift, positions exact
    # segment error rotation (L + 1) eps over length L; translation stays exact (rolling about the motion axis)
    e = od.kitti_odometry_errors(gt, pred, align=None)
    mean_inv_len = (90 / 100 + 80 / 200 + 70 / 300 + 60 / 400 + 50 / 500 + 40 / 600 + 30 / 700 + 20 / 800) / 440
    assert e["r_err"] == pytest.approx(math.degrees(eps) * 100 * (1 + mean_inv_len))  # 5.7546 deg / 100 m
    assert e["t_err"] == pytest.approx(0.0, abs=1e-9)


def test_errors_on_bad_input():
    with pytest.raises(ValueError, match="no segment"):
        od.kitti_odometry_errors(_straight(50), _straight(50))
    with pytest.raises(ValueError, match="align"):
        od.kitti_odometry_errors(_straight(50), _straight(50), align="sim3")
    with pytest.raises(ValueError, match=r"\[N,4,4\]"):
        od.ate(np.eye(4), np.eye(4))


def test_constant_velocity_baseline():
    """The straight line at constant speed: exact on a straight drive (after the 7-DoF alignment sets its speed and
    direction), and on a drive turning 0.3 degrees per metre it misses all the turning: r_err 30 deg / 100 m."""
    line = od.constant_velocity_poses(350)
    assert line.shape == (350, 4, 4) and np.array_equal(line[:, :3, :3], np.tile(np.eye(3), (350, 1, 1)))
    straight = _similarity(_straight(350, 0.8), _rot([0, 1, 0], 0.4), 1.0, np.array([3.0, 0.0, -2.0]))
    on_straight = od.kitti_odometry_errors(straight, line)
    assert on_straight["t_err"] < 1e-6 and on_straight["r_err"] < 1e-4  # acos near 1: round-off only
    on_curve = od.kitti_odometry_errors(_curve(350), line)
    # each segment ends one frame past its length (the devkit's strict rule): 30.3 / 100 m, 60.3 / 200 m, ...
    assert 30.1 < on_curve["r_err"] <= 30.3 and on_curve["t_err"] > 10.0
    with pytest.raises(ValueError, match="at least one frame"):
        od.constant_velocity_poses(0)
