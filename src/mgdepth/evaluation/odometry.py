"""Trajectory metrics exactly as the field computes them.

* KITTI odometry drift (the official devkit ``evaluate_odometry.cpp``, also Huangying-Zhan's
  kitti-odom-eval): path distances from the ground truth, sub-sequences of 100..800 m starting every
  10th frame, pose error ``inv(inv(P_f) P_l) @ inv(G_f) G_l``, t_err pooled over every segment of
  every length in % and r_err in deg/100 m. :func:`kitti_odometry_errors` is vectorised;
  :func:`kitti_odometry_errors_reference` is the devkit's loop, kept for tests and the benchmark.
* Alignment before the metrics, as kitti-odom-eval: both trajectories anchored at the first
  predicted frame, then ``none`` / ``scale`` (least-squares scale on positions) / ``6dof`` / ``7dof``
  (Umeyama SE(3) / Sim(3) on positions).
* ATE (RMSE of positions), RPE between frames ``delta`` apart (means, as kitti-odom-eval), and
  SfMLearner's 5-frame snippet ATE.

Every function takes (N,4,4) camera-to-world poses (float64).
"""

from __future__ import annotations

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.poses import Trajectory

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP_SIZE = 10
ALIGN_MODES = ("none", "scale", "6dof", "7dof")
# evo's and the TUM benchmark's default for associating timestamps (seconds).
TUM_MAX_TIME_DIFF = 0.01


# --------------------------------------------------------------------------- small helpers


def _as_poses(poses: np.ndarray | Trajectory, what: str) -> np.ndarray:
    arr = poses.poses if isinstance(poses, Trajectory) else poses
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)) or arr.shape[0] == 0:
        raise MgdepthError(f"{what} poses must be a non-empty (N,4,4) array, got shape {arr.shape}")
    if arr.shape[1] == 3:
        full = np.tile(np.eye(4), (arr.shape[0], 1, 1))
        full[:, :3, :] = arr
        arr = full
    if not np.isfinite(arr).all():
        raise MgdepthError(f"{what} poses contain NaN or Inf")
    return arr


def rotation_angle(E: np.ndarray) -> np.ndarray:
    """The devkit's rotation error of (..., 4, 4) or (..., 3, 3) matrices: acos of the clamped
    ``0.5 (trace - 1)``, in radians."""
    d = 0.5 * (E[..., 0, 0] + E[..., 1, 1] + E[..., 2, 2] - 1.0)
    return np.arccos(np.clip(d, -1.0, 1.0))


def translation_norm(E: np.ndarray) -> np.ndarray:
    dx, dy, dz = E[..., 0, 3], E[..., 1, 3], E[..., 2, 3]
    return np.sqrt(dx**2 + dy**2 + dz**2)


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length at each frame (frame 0 at 0), summed in frame order like the devkit."""
    t = poses[:, :3, 3]
    d = t[:-1] - t[1:]
    steps = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
    return np.concatenate([[0.0], np.cumsum(steps)])


def resolve_indices(n_gt: int, n_pred: int, pred_indices: np.ndarray | None) -> np.ndarray:
    """Ground-truth frame index of every predicted pose (identity when both have every frame)."""
    if pred_indices is None:
        if n_pred != n_gt:
            raise MgdepthError(
                f"the prediction has {n_pred} poses and the ground truth {n_gt}, and the prediction has no "
                "frame indices; write every frame, or use the 13-column KITTI format (frame index first)."
            )
        return np.arange(n_gt)
    idx = np.asarray(pred_indices)
    if idx.shape != (n_pred,) or not np.issubdtype(idx.dtype, np.integer):
        raise MgdepthError(
            f"frame indices must be {n_pred} integers, got shape {idx.shape} dtype {idx.dtype}"
        )
    if idx.min() < 0 or idx.max() >= n_gt:
        raise MgdepthError(
            f"prediction frame index {int(idx.max()) if idx.max() >= n_gt else int(idx.min())} is outside "
            f"the ground truth's frames 0..{n_gt - 1}; is this the right sequence?"
        )
    if np.any(np.diff(idx) <= 0):
        raise MgdepthError("prediction frame indices must be strictly increasing")
    return idx.astype(np.int64)


def associate_timestamps(
    gt_stamps: np.ndarray, pred_stamps: np.ndarray, max_diff: float = TUM_MAX_TIME_DIFF
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-timestamp association: returns (pred rows kept, gt index of each).

    Each prediction takes its nearest ground-truth stamp if within ``max_diff`` seconds; when several
    predictions pick the same ground-truth frame only the closest keeps it."""
    gt_stamps = np.asarray(gt_stamps, dtype=np.float64)
    pred_stamps = np.asarray(pred_stamps, dtype=np.float64)
    right = (
        np.clip(np.searchsorted(gt_stamps, pred_stamps), 1, len(gt_stamps) - 1)
        if len(gt_stamps) > 1
        else None
    )
    if right is None:
        nearest = np.zeros(len(pred_stamps), dtype=np.int64)
    else:
        left = right - 1
        nearest = np.where(
            np.abs(gt_stamps[left] - pred_stamps) <= np.abs(gt_stamps[right] - pred_stamps), left, right
        )
    diff = np.abs(gt_stamps[nearest] - pred_stamps)
    ok = diff <= max_diff
    # Among predictions sharing one gt frame keep the closest: sort by (gt index, diff), keep firsts.
    rows = np.flatnonzero(ok)
    order = np.lexsort((diff[rows], nearest[rows]))
    rows = rows[order]
    first = np.ones(len(rows), dtype=bool)
    first[1:] = nearest[rows][1:] != nearest[rows][:-1]
    rows = np.sort(rows[first])
    return rows, nearest[rows]


def match_trajectories(
    gt: Trajectory | np.ndarray, pred: Trajectory | np.ndarray, max_time_diff: float = TUM_MAX_TIME_DIFF
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(all gt poses, matched predicted poses, gt index of each predicted pose).

    KITTI 13-column predictions match by frame index; TUM trajectories by timestamp; otherwise
    the two must have the same number of poses."""
    gt_poses = _as_poses(gt, "ground-truth")
    pred_poses = _as_poses(pred, "predicted")
    gt_t = gt if isinstance(gt, Trajectory) else None
    pred_t = pred if isinstance(pred, Trajectory) else None
    if (
        gt_t is not None
        and pred_t is not None
        and gt_t.timestamps is not None
        and pred_t.timestamps is not None
    ):
        rows, idx = associate_timestamps(gt_t.timestamps, pred_t.timestamps, max_time_diff)
        if len(rows) < 2:
            raise MgdepthError(
                f"only {len(rows)} of {len(pred_poses)} predicted timestamps lie within {max_time_diff} s of "
                "a ground-truth timestamp; are both files from the same sequence and clock?"
            )
        return gt_poses, pred_poses[rows], idx
    indices = pred_t.frame_indices if pred_t is not None else None
    idx = resolve_indices(len(gt_poses), len(pred_poses), indices)
    return gt_poses, pred_poses, idx


# --------------------------------------------------------------------------- KITTI drift metric


def _summarise(first: np.ndarray, t_rel: np.ndarray, r_rel: np.ndarray, seg_len: np.ndarray, lengths) -> dict:
    """Pool per-segment errors (already divided by length) into the devkit's averages."""
    n = len(t_rel)
    per_length = []
    for length in lengths:
        sel = seg_len == length
        k = int(sel.sum())
        per_length.append(
            {
                "length": float(length),
                "t_err": float(t_rel[sel].mean() * 100.0) if k else None,
                "r_err": float(np.degrees(r_rel[sel].mean()) * 100.0) if k else None,
                "n_segments": k,
            }
        )
    return {
        "t_err": float(t_rel.mean() * 100.0) if n else float("nan"),
        "r_err": float(np.degrees(r_rel.mean()) * 100.0) if n else float("nan"),
        "n_segments": n,
        "per_length": per_length,
        "segment_first_frames": first,
    }


def kitti_odometry_errors(
    gt_poses: np.ndarray,
    pred_poses: np.ndarray,
    pred_indices: np.ndarray | None = None,
    lengths: tuple[float, ...] = KITTI_LENGTHS,
    step_size: int = KITTI_STEP_SIZE,
) -> dict:
    """KITTI devkit drift: ``t_err`` (%), ``r_err`` (deg/100 m), ``per_length``, ``n_segments``.

    ``gt_poses`` holds every ground-truth frame (distances come from the whole gt path and segments
    start at gt frames 0, 10, 20, ...); a segment counts only if both its end frames were predicted.
    Vectorised: one searchsorted for every segment end, batched 4x4 inverses for the errors."""
    gt = _as_poses(gt_poses, "ground-truth")
    pred = _as_poses(pred_poses, "predicted")
    idx = resolve_indices(len(gt), len(pred), pred_indices)
    n = len(gt)
    present = np.zeros(n, dtype=bool)
    present[idx] = True
    pred_full = np.tile(np.eye(4), (n, 1, 1))
    pred_full[idx] = pred

    dist = trajectory_distances(gt)
    lengths_arr = np.asarray(lengths, dtype=np.float64)
    first = np.arange(0, n, step_size)
    # First frame strictly beyond dist[first] + length (the devkit's lastFrameFromSegmentLength).
    last = np.searchsorted(dist, dist[first][:, None] + lengths_arr[None, :], side="right")
    ok = last < n
    last_c = np.minimum(last, n - 1)
    ok &= present[first][:, None] & present[last_c]
    f = np.broadcast_to(first[:, None], last.shape)[ok]  # row-major: frame outer, length inner (devkit order)
    l_ = last[ok]
    seg_len = np.broadcast_to(lengths_arr[None, :], last.shape)[ok]

    rel_gt = np.linalg.inv(gt[f]) @ gt[l_]
    rel_pred = np.linalg.inv(pred_full[f]) @ pred_full[l_]
    err = np.linalg.inv(rel_pred) @ rel_gt
    return _summarise(f, translation_norm(err) / seg_len, rotation_angle(err) / seg_len, seg_len, lengths)


def kitti_odometry_errors_reference(
    gt_poses: np.ndarray,
    pred_poses: np.ndarray,
    pred_indices: np.ndarray | None = None,
    lengths: tuple[float, ...] = KITTI_LENGTHS,
    step_size: int = KITTI_STEP_SIZE,
) -> dict:
    """The devkit's per-segment loop, line for line (slow); the vectorised version must agree."""
    gt = _as_poses(gt_poses, "ground-truth")
    pred = _as_poses(pred_poses, "predicted")
    idx = resolve_indices(len(gt), len(pred), pred_indices)
    poses_result = {int(i): pred[k] for k, i in enumerate(idx)}
    dist = [0.0]
    for i in range(len(gt) - 1):
        dx = gt[i, 0, 3] - gt[i + 1, 0, 3]
        dy = gt[i, 1, 3] - gt[i + 1, 1, 3]
        dz = gt[i, 2, 3] - gt[i + 1, 2, 3]
        dist.append(dist[i] + np.sqrt(dx**2 + dy**2 + dz**2))
    firsts, t_rel, r_rel, seg_len = [], [], [], []
    for first in range(0, len(gt), step_size):
        for length in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1 or last not in poses_result or first not in poses_result:
                continue
            delta_gt = np.linalg.inv(gt[first]) @ gt[last]
            delta_pred = np.linalg.inv(poses_result[first]) @ poses_result[last]
            err = np.linalg.inv(delta_pred) @ delta_gt
            a, b, c = err[0, 0], err[1, 1], err[2, 2]
            r = np.arccos(max(min(0.5 * (a + b + c - 1.0), 1.0), -1.0))
            t = np.sqrt(err[0, 3] ** 2 + err[1, 3] ** 2 + err[2, 3] ** 2)
            firsts.append(first)
            r_rel.append(r / length)
            t_rel.append(t / length)
            seg_len.append(length)
    return _summarise(
        np.asarray(firsts, dtype=np.int64),
        np.asarray(t_rel, dtype=np.float64),
        np.asarray(r_rel, dtype=np.float64),
        np.asarray(seg_len, dtype=np.float64),
        lengths,
    )


# --------------------------------------------------------------------------- alignment


def anchor(poses: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Express poses relative to ``reference`` (default: the first pose): ``inv(P_ref) @ P_i``."""
    ref = poses[0] if reference is None else reference
    return np.linalg.inv(ref) @ poses


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R, t, c) with dst ~ c R src + t for (n,3) point sets (Umeyama 1991)."""
    n = src.shape[0]
    mean_s, mean_d = src.mean(axis=0), dst.mean(axis=0)
    sc, dc = src - mean_s, dst - mean_d
    sigma_s = float((sc**2).sum() / n)
    cov = dc.T @ sc / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2, 2] = -1.0  # keep a proper rotation
    R = U @ S @ Vt
    if with_scale:
        if sigma_s <= 0.0:
            raise MgdepthError("the predicted trajectory does not move; a Sim(3) alignment is undefined")
        c = float(np.trace(np.diag(D) @ S) / sigma_s)
    else:
        c = 1.0
    t = mean_d - c * R @ mean_s
    return R, t, c


def align(gt: np.ndarray, pred: np.ndarray, mode: str = "scale") -> tuple[np.ndarray, dict]:
    """Align matched predicted poses to gt on positions; returns (aligned poses, parameters).

    ``scale``: s = sum(p . g) / sum(p . p) applied to translations (kitti-odom-eval's scale
    optimisation). ``6dof``/``7dof``: Umeyama SE(3)/Sim(3); the pose becomes ``T @ [R_p | s t_p]``."""
    if mode not in ALIGN_MODES:
        raise MgdepthError(f"unknown alignment {mode!r}; use one of {', '.join(ALIGN_MODES)}")
    gt = _as_poses(gt, "ground-truth")
    pred = _as_poses(pred, "predicted")
    if gt.shape != pred.shape:
        raise MgdepthError(f"alignment needs matched poses, got {gt.shape} and {pred.shape}")
    out = pred.copy()
    R, t, s = np.eye(3), np.zeros(3), 1.0
    X, Y = pred[:, :3, 3], gt[:, :3, 3]
    if mode == "scale":
        denom = float(np.sum(X**2))
        if denom <= 0.0:
            raise MgdepthError("the predicted trajectory does not move; scale alignment is undefined")
        s = float(np.sum(X * Y) / denom)
        out[:, :3, 3] *= s
    elif mode in ("6dof", "7dof"):
        R, t, s = umeyama(X, Y, with_scale=mode == "7dof")
        out[:, :3, 3] *= s
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        out = T @ out
    return out, {"mode": mode, "scale": s, "rotation": R.tolist(), "translation": t.tolist()}


# --------------------------------------------------------------------------- ATE / RPE / snippets


def ate(gt: np.ndarray, pred: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of position differences (metres) of matched poses."""
    d = gt[:, :3, 3] - pred[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def rpe(gt: np.ndarray, pred: np.ndarray, delta: int = 1) -> dict:
    """Relative pose error between matched poses ``delta`` apart, as kitti-odom-eval: error
    ``inv(G_i^-1 G_j) @ P_i^-1 P_j``; means of its translation norm (m) and angle (deg)."""
    if delta < 1 or len(gt) <= delta:
        raise MgdepthError(f"RPE needs more than delta={delta} poses, got {len(gt)}")
    rel_gt = np.linalg.inv(gt[:-delta]) @ gt[delta:]
    rel_pred = np.linalg.inv(pred[:-delta]) @ pred[delta:]
    err = np.linalg.inv(rel_gt) @ rel_pred
    return {
        "rpe_trans": float(translation_norm(err).mean()),
        "rpe_rot": float(np.degrees(rotation_angle(err)).mean()),
        "rpe_delta": delta,
    }


def snippet_ate_errors(gt_snippets: np.ndarray, pred_snippets: np.ndarray) -> np.ndarray:
    """SfMLearner's ``compute_ate`` for (S,L,4,4) snippet pairs: both re-anchored at their first
    frame, first positions made to coincide, least-squares scale, then
    ``sqrt(sum of squared errors) / L`` (SfMLearner's normalisation, not a plain RMSE)."""
    g = np.linalg.inv(gt_snippets[:, :1]) @ gt_snippets
    p = np.linalg.inv(pred_snippets[:, :1]) @ pred_snippets
    gx, px = g[:, :, :3, 3], p[:, :, :3, 3]
    px = px + (gx[:, :1] - px[:, :1])
    denom = np.sum(px**2, axis=(1, 2))
    scale = np.divide(np.sum(gx * px, axis=(1, 2)), denom, out=np.zeros_like(denom), where=denom > 0)
    errors = px * scale[:, None, None] - gx
    return np.sqrt(np.sum(errors**2, axis=(1, 2))) / gx.shape[1]


def snippet_ate(gt: np.ndarray, pred: np.ndarray, length: int = 5) -> dict:
    """Mean and std of the snippet ATE over every window of ``length`` consecutive matched poses."""
    if length < 2 or len(gt) < length:
        raise MgdepthError(f"snippet ATE needs at least {max(length, 2)} poses and length >= 2")
    windows = np.arange(len(gt) - length + 1)[:, None] + np.arange(length)[None, :]
    errs = snippet_ate_errors(gt[windows], pred[windows])
    return {
        "mean": float(errs.mean()),
        "std": float(errs.std()),
        "length": length,
        "n_snippets": int(len(errs)),
    }


# --------------------------------------------------------------------------- the whole evaluation


def evaluate_trajectory(
    gt: Trajectory | np.ndarray,
    pred: Trajectory | np.ndarray,
    align_mode: str = "scale",
    snippet_length: int = 5,
    rpe_delta: int = 1,
) -> dict:
    """Match, anchor at the first predicted frame, align, then every metric (kitti-odom-eval order).

    Returns plain floats/lists (JSON-ready) plus ``aligned_poses``/``gt_poses_matched`` arrays for plots."""
    gt_all, pred_m, idx = match_trajectories(gt, pred)
    # One rigid transform for every gt frame keeps the gt path lengths unchanged.
    gt_all = anchor(gt_all, gt_all[idx[0]])
    pred_m = anchor(pred_m)
    gt_m = gt_all[idx]
    aligned, params = align(gt_m, pred_m, align_mode)
    kitti = kitti_odometry_errors(gt_all, aligned, idx)
    result = {
        "t_err": kitti["t_err"],
        "r_err": kitti["r_err"],
        "n_segments": kitti["n_segments"],
        "per_length": kitti["per_length"],
        "ate": ate(gt_m, aligned),
        **rpe(gt_m, aligned, rpe_delta),
        "alignment": params,
        "n_frames": int(len(idx)),
        "n_gt_frames": int(len(gt_all)),
        "first_frame": int(idx[0]),
    }
    if len(idx) >= snippet_length:
        result["snippet_ate"] = snippet_ate(gt_m, aligned, snippet_length)
    result["aligned_poses"] = aligned
    result["gt_poses_matched"] = gt_m
    return result
