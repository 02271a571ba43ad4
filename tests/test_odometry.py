"""Trajectory metrics: vectorised KITTI drift == the devkit loop (on real results), closed-form cases,
alignment, ATE / RPE / snippet ATE, frame matching, and the eval-pose command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mgdepth.cli import main
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.odometry import (
    align,
    anchor,
    associate_timestamps,
    ate,
    evaluate_trajectory,
    kitti_odometry_errors,
    kitti_odometry_errors_reference,
    rpe,
    snippet_ate,
    snippet_ate_errors,
    trajectory_distances,
)
from mgdepth.poses import Trajectory, read_kitti_poses, read_tum_trajectory

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI = SHARED / "kitti_odom"
needs_data = pytest.mark.skipif(not KITTI.is_dir(), reason=f"reference data absent: {KITTI}")


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def straight_line(n: int, step: float = 1.0) -> np.ndarray:
    """Camera driving along +z, ``step`` metres a frame."""
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = np.arange(n) * step
    return P


def _assert_same(a: dict, b: dict) -> None:
    assert a["n_segments"] == b["n_segments"]
    np.testing.assert_array_equal(a["segment_first_frames"], b["segment_first_frames"])
    assert a["t_err"] == pytest.approx(b["t_err"], rel=1e-12)
    assert a["r_err"] == pytest.approx(b["r_err"], rel=1e-10)
    for x, y in zip(a["per_length"], b["per_length"], strict=True):
        assert x["n_segments"] == y["n_segments"]
        assert x["t_err"] == pytest.approx(y["t_err"], rel=1e-12)
        assert x["r_err"] == pytest.approx(y["r_err"], rel=1e-10)


# --------------------------------------------------------------------------- KITTI drift


@needs_data
@pytest.mark.parametrize("example", ["kitti-odom-eval_result_example_1", "kitti-odom-eval_result_example_0"])
def test_vectorised_equals_devkit_loop_on_real_results(example):
    gt = read_kitti_poses(KITTI / "gt_poses" / "09.txt")
    pred = read_kitti_poses(KITTI / example / "09.txt")
    fast = kitti_odometry_errors(gt.poses, pred.poses, pred.frame_indices)
    slow = kitti_odometry_errors_reference(gt.poses, pred.poses, pred.frame_indices)
    _assert_same(fast, slow)
    assert fast["n_segments"] > 900  # sequence 09 is 1.7 km: most of 8 x 160 segments exist
    if example.endswith("0"):  # frames 0, 1 missing: segments from frame 0 are skipped
        assert fast["segment_first_frames"].min() == 10


@needs_data
def test_real_result_after_scale_alignment_matches_manual_pipeline():
    """kitti-odom-eval --align scale, step by step: anchor both at the first predicted frame, one
    least-squares scale on positions, then the devkit loop."""
    gt = read_kitti_poses(KITTI / "gt_poses" / "09.txt").poses
    pred = read_kitti_poses(KITTI / "kitti-odom-eval_result_example_1" / "09.txt").poses
    g = np.linalg.inv(gt[0]) @ gt
    p = np.linalg.inv(pred[0]) @ pred
    s = np.sum(p[:, :3, 3] * g[:, :3, 3]) / np.sum(p[:, :3, 3] ** 2)
    p[:, :3, 3] *= s
    expected = kitti_odometry_errors_reference(g, p)
    result = evaluate_trajectory(Trajectory(gt), Trajectory(pred), align_mode="scale")
    assert result["alignment"]["scale"] == pytest.approx(s, rel=1e-14)
    assert result["t_err"] == pytest.approx(expected["t_err"], rel=1e-12)
    assert result["r_err"] == pytest.approx(expected["r_err"], rel=1e-10)
    # Alignment never changes rotations, so r_err is the same for every mode but 6/7dof's global R
    r_none = evaluate_trajectory(Trajectory(gt), Trajectory(pred), align_mode="none")["r_err"]
    assert r_none == pytest.approx(result["r_err"], rel=1e-12)
    assert 2.0 < result["t_err"] < 3.5 and 0.2 < result["r_err"] < 0.4  # sanity: a good VO result


def test_scaled_translation_gives_exact_drift():
    gt = straight_line(1000)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.1  # 10 % too long everywhere
    out = kitti_odometry_errors(gt, pred)
    assert out["r_err"] == 0.0
    # dist[j] = j: the last frame is first + L + 1 (strictly beyond L m), so the error is 0.1 (L + 1)
    # over L metres, and segments start at first <= 998 - L, every 10 frames
    lengths = np.arange(100, 900, 100)
    counts = np.array([len(range(0, 999 - length, 10)) for length in lengths])
    for row, length, count in zip(out["per_length"], lengths, counts, strict=True):
        assert row["n_segments"] == count
        assert row["t_err"] == pytest.approx(10.0 * (length + 1) / length, rel=1e-12)
    pooled = np.sum(counts * 10.0 * (lengths + 1) / lengths) / counts.sum()  # every segment weighs the same
    assert out["t_err"] == pytest.approx(pooled, rel=1e-12)


def test_rotation_drift_uses_strictly_beyond_last_frame():
    eps = 1e-4
    gt = straight_line(1000)
    pred = gt.copy()
    pred[:, :3, :3] = np.stack([_rot_y(i * eps) for i in range(1000)])
    out = kitti_odometry_errors(gt, pred)
    ref = kitti_odometry_errors_reference(gt, pred)
    _assert_same(out, ref)
    # every segment of length L spans L + 1 frames: angle (L + 1) eps over L metres
    for row in out["per_length"]:
        L = row["length"]
        assert row["r_err"] == pytest.approx(np.degrees((L + 1) * eps / L) * 100, rel=1e-6)


def test_missing_frames_and_length_mismatch():
    gt = straight_line(500)
    pred = gt[5:].copy()
    with pytest.raises(MgdepthError, match="has no frame indices"):
        kitti_odometry_errors(gt, pred)
    out = kitti_odometry_errors(gt, pred, np.arange(5, 500))
    assert out["t_err"] == pytest.approx(0.0, abs=1e-12)
    assert out["segment_first_frames"].min() == 10
    assert out["n_segments"] == kitti_odometry_errors_reference(gt, pred, np.arange(5, 500))["n_segments"]
    with pytest.raises(MgdepthError, match="outside the ground truth"):
        kitti_odometry_errors(gt, pred, np.arange(10, 505))
    short = kitti_odometry_errors(straight_line(50), straight_line(50))
    assert short["n_segments"] == 0 and np.isnan(short["t_err"])


def test_trajectory_distances():
    P = straight_line(4)
    P[:, 0, 3] = [0, 3, 3, 3]
    P[:, 2, 3] = [0, 4, 4, 5]
    np.testing.assert_allclose(trajectory_distances(P), [0, 5, 5, 6])


# --------------------------------------------------------------------------- alignment


def _random_trajectory(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    P = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        P[i, :3, :3] = _rot_y(rng.normal(0, 0.5)) @ _rot_y(0.1 * i)
    P[:, :3, 3] = np.cumsum(rng.normal(0, 1.0, (n, 3)), axis=0)
    return P


def test_scale_alignment_recovers_scale():
    gt = _random_trajectory(50)
    pred = gt.copy()
    pred[:, :3, 3] /= 2.5
    aligned, params = align(gt, pred, "scale")
    assert params["scale"] == pytest.approx(2.5, rel=1e-12)
    assert ate(gt, aligned) == pytest.approx(0.0, abs=1e-10)
    none, p0 = align(gt, pred, "none")
    np.testing.assert_array_equal(none, pred)
    assert p0["scale"] == 1.0


@pytest.mark.parametrize("mode", ["6dof", "7dof"])
def test_umeyama_recovers_similarity(mode):
    gt = _random_trajectory(60, seed=1)
    s_true = 0.37 if mode == "7dof" else 1.0
    T = np.eye(4)
    T[:3, :3] = _rot_y(1.2) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    T[:3, 3] = [5.0, -2.0, 7.0]
    # pred = inverse similarity applied to gt, so aligning must undo it
    pred = np.linalg.inv(T) @ gt
    pred[:, :3, 3] *= s_true
    aligned, params = align(gt, pred, mode)
    assert params["scale"] == pytest.approx(1.0 / s_true, rel=1e-10)
    np.testing.assert_allclose(aligned, gt, atol=1e-9)


def test_anchor():
    P = _random_trajectory(5)
    A = anchor(P)
    np.testing.assert_allclose(A[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(P[0] @ A[3], P[3], atol=1e-12)


# --------------------------------------------------------------------------- ATE / RPE / snippets


def test_ate_and_rpe_by_hand():
    gt = straight_line(20)
    pred = gt.copy()
    pred[:, :3, 3] += [3.0, 4.0, 0.0]
    assert ate(gt, pred) == pytest.approx(5.0)
    assert rpe(gt, pred)["rpe_trans"] == pytest.approx(0.0, abs=1e-12)
    longer = gt.copy()
    longer[:, 2, 3] *= 1.1  # 1.1 m steps for 1 m
    r = rpe(gt, longer)
    assert r["rpe_trans"] == pytest.approx(0.1, rel=1e-9)
    assert r["rpe_rot"] == 0.0
    r2 = rpe(gt, longer, delta=3)
    assert r2["rpe_trans"] == pytest.approx(0.3, rel=1e-9)
    turning = gt.copy()
    turning[:, :3, :3] = np.stack([_rot_y(np.radians(2.0) * i) for i in range(20)])
    assert rpe(gt, turning)["rpe_rot"] == pytest.approx(2.0, rel=1e-9)


def test_snippet_ate_sfmlearner_formula():
    gt = straight_line(3)
    pred = straight_line(3)
    gt[:, 0, 3] = [0.0, 1.0, 2.0]
    pred[:, 0, 3] = [0.0, 1.0, 3.0]
    gt[:, 2, 3] = pred[:, 2, 3] = 0.0
    # scale = (1 + 6) / (1 + 9) = 0.7; errors (0, -0.3, 0.1); sqrt(0.1) / 3 (SfMLearner divides by N)
    err = snippet_ate_errors(gt[None], pred[None])
    assert err[0] == pytest.approx(np.sqrt(0.1) / 3, rel=1e-12)
    # any global scale or rigid motion of the prediction leaves every snippet error unchanged
    traj = _random_trajectory(30, seed=3)
    moved = np.linalg.inv(traj[4]) @ traj
    moved[:, :3, 3] *= 7.0
    out = snippet_ate(traj, moved, 5)
    assert out["n_snippets"] == 26 and out["mean"] == pytest.approx(0.0, abs=1e-9)


def test_associate_timestamps_one_to_one():
    gt = np.arange(0.0, 1.0, 0.1)
    pred = np.array([0.004, 0.102, 0.105, 0.5, 0.95])  # 0.95 is 0.05 s away: dropped
    rows, idx = associate_timestamps(gt, pred, 0.01)
    np.testing.assert_array_equal(rows, [0, 1, 3])  # 0.105 loses gt 0.1 to the closer 0.102
    np.testing.assert_array_equal(idx, [0, 1, 5])


# --------------------------------------------------------------------------- command


@needs_data
def test_eval_pose_command_json_and_plots(tmp_path, capsys):
    gt = KITTI / "gt_poses" / "10.txt"
    pred = KITTI / "kitti-odom-eval_result_example_0" / "10.txt"
    out = tmp_path / "r.json"
    rc = main(
        [
            "eval-pose",
            "--pred",
            str(pred),
            "--gt",
            str(gt),
            "--json",
            str(out),
            "--plot",
            str(tmp_path / "t.png"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "t_err (%)" in text and "1197 matched of 1201" in text
    data = json.loads(out.read_text())
    expected = evaluate_trajectory(read_kitti_poses(gt), read_kitti_poses(pred), "scale")
    for key in ("t_err", "r_err", "ate", "rpe_trans", "rpe_rot"):
        assert data[key] == pytest.approx(expected[key], rel=1e-12)
    assert data["alignment"]["mode"] == "scale" and data["n_frames"] == 1197 and data["first_frame"] == 4
    assert [row["length"] for row in data["per_length"]] == [100.0 * k for k in range(1, 9)]
    # A real monocular result on seq 10: rotations of the right size, the drift in its translations.
    b = data["breakdown"]
    assert b["rotation_scale"] == pytest.approx(1.0, abs=0.02) and "where the drift comes from" in text
    assert b["true_translations"]["t_err"] < 0.25 * data["t_err"] < b["true_rotations"]["t_err"]
    for name in ("t.png", "t_per_length.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@needs_data
def test_eval_pose_command_errors(tmp_path, capsys):
    rc = main(
        [
            "eval-pose",
            "--pred",
            str(SHARED / "evo" / "KITTI_00_ORB.txt"),
            "--gt",
            str(KITTI / "gt_poses" / "09.txt"),
        ]
    )
    assert rc == 2
    assert "4541 poses and the ground truth 1591" in capsys.readouterr().err


@needs_data
def test_eval_pose_tum(tmp_path):
    gt = SHARED / "evo" / "freiburg1_xyz-groundtruth.txt"
    pred = SHARED / "evo" / "freiburg1_xyz-rgbdslam.txt"
    out = tmp_path / "tum.json"
    assert (
        main(["eval-pose", "--pred", str(pred), "--gt", str(gt), "--align", "6dof", "--json", str(out)]) == 0
    )
    def refuse(token):
        raise AssertionError(f"{token} is not JSON")

    data = json.loads(out.read_text(), parse_constant=refuse)  # strict JSON: no NaN anywhere
    assert data["t_err"] is None and data["n_segments"] == 0  # a desk scene: no 100 m sub-sequence
    assert data["per_length"] and all(row["t_err"] is None for row in data["per_length"])
    # independent check: nearest-stamp pairs, Umeyama SE(3), RMSE
    g, p = read_tum_trajectory(gt), read_tum_trajectory(pred)
    rows, idx = associate_timestamps(g.timestamps, p.timestamps)
    assert data["n_frames"] == len(rows) > 700
    G = anchor(g.poses, g.poses[idx[0]])[idx]
    aligned, _ = align(G, anchor(p.poses[rows]), "6dof")
    assert data["ate"] == pytest.approx(ate(G, aligned), rel=1e-12)
    assert data["ate"] < 0.05  # rgbdslam on fr1/xyz is centimetre-accurate


@pytest.mark.skipif(not (SHARED / "evo").is_dir(), reason=f"reference data absent: {SHARED / 'evo'}")
def test_orbslam2_stereo_kitti00_matches_published_figures():
    """evo's KITTI_00_ORB.txt (ORB-SLAM2 stereo): the ORB-SLAM2 paper (Mur-Artal & Tardos 2017,
    Table II) reports t_rel 0.70 %, r_rel 0.25 deg/100 m and ATE 1.3 m on sequence 00 (metric stereo:
    no scale; ATE after an SE(3) alignment)."""
    gt = read_kitti_poses(SHARED / "evo" / "KITTI_00_gt.txt")
    orb = read_kitti_poses(SHARED / "evo" / "KITTI_00_ORB.txt")
    metric = evaluate_trajectory(gt, orb, align_mode="none")
    assert round(metric["t_err"], 2) == 0.70 and round(metric["r_err"], 2) == 0.25
    se3 = evaluate_trajectory(gt, orb, align_mode="6dof")
    assert round(se3["ate"], 1) == 1.3
    assert se3["t_err"] == pytest.approx(metric["t_err"], rel=1e-9)  # a rigid motion cannot change drift


# evo's own APE results on these files (evo_ape kitti KITTI_00_gt.txt KITTI_00_X.txt -a: translation
# part, SE(3) Umeyama alignment), from the stats.json of MichaelGrupp/evo test/data/res_files/orb_ape.zip
# and sptam_ape.zip (commit 26d0953d4da0f0cb56f90ba6269a15e72f69d3ad): figures of an external tool.
EVO_APE_RMSE = {"KITTI_00_ORB.txt": 1.3034497145650266, "KITTI_00_SPTAM.txt": 3.738487907582613}


@pytest.mark.skipif(not (SHARED / "evo").is_dir(), reason=f"reference data absent: {SHARED / 'evo'}")
@pytest.mark.parametrize("name", sorted(EVO_APE_RMSE))
def test_ate_matches_evo_ape_on_kitti00(name):
    """mgdepth anchors both trajectories at the first frame as kitti-odom-eval does (P <- inv(P0) P). The
    files' first rotations are orthonormal only to ~1e-7, so that anchoring is not exactly rigid and moves
    the RMSE in the 6th digit; Umeyama on the raw positions (evo) gives evo's figure to 1e-12."""
    gt = read_kitti_poses(SHARED / "evo" / "KITTI_00_gt.txt")
    est = read_kitti_poses(SHARED / "evo" / name)
    result = evaluate_trajectory(gt, est, align_mode="6dof")
    assert result["ate"] == pytest.approx(EVO_APE_RMSE[name], rel=1e-5)
    aligned, _ = align(gt.poses, est.poses, "6dof")  # no anchoring: evo's procedure
    assert ate(gt.poses, aligned) == pytest.approx(EVO_APE_RMSE[name], rel=1e-12)
