"""Where a predicted trajectory's drift comes from: its rotations or its translations.

A chained odometry's t_err mixes two very different errors: a heading error, which every later frame
inherits, and errors of each step's translation. Issue 11's measurement of the shipped PoseNet found the
first dominating (its rotations a quarter to a half of the true ones, while its translations, chained
with the true rotations, gave t_err near 1 %), so the report shows the split for every model:

* ``rotation_scale``: least-squares slope of the predicted frame-to-frame rotation vectors on the true
  ones (1 = rotations of the right size, 0 = none; a network that cannot see a rotation regresses it
  towards zero);
* ``rotation_error_deg`` / ``true_rotation_deg``: mean angle of R_pred^T R_gt and of R_gt per step;
* ``direction_error_deg``: median angle between predicted and true translation directions;
* ``speed_slope``: slope of the predicted step lengths (divided by their median ratio to the truth) on
  the true ones, centred (1 = each step's speed followed, 0 = one speed for every step);
* ``true_rotations`` / ``true_translations``: t_err and r_err (scale-aligned, as the trajectory rows)
  of the trajectory chained from the prediction's translations with the true rotations, and from its
  rotations with the true translations. The smaller t_err of the two names the part that limits it.

Frame-to-frame transforms are T_{i->i+1} = inv(P_{i+1}) P_i of (N,4,4) camera-to-world poses; a global
rigid motion or scale of either trajectory changes none of the figures.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mgdepth.errors import MgdepthError
from mgdepth.evaluation.odometry import evaluate_trajectory
from mgdepth.poses import rigid_inverse
from mgdepth.poses.trajectory import chain_relative_poses


def frame_to_frame(poses: np.ndarray) -> np.ndarray:
    """T_{i->i+1} (N-1,4,4) of camera-to-world poses (N,4,4)."""
    poses = np.asarray(poses, dtype=np.float64)
    return rigid_inverse(poses[1:]) @ poses[:-1]


def _compose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T


def _drift(gt_poses: np.ndarray, relative: np.ndarray) -> dict[str, float]:
    r = evaluate_trajectory(gt_poses, chain_relative_poses(relative), align_mode="scale")
    return {"t_err": r["t_err"], "r_err": r["r_err"]}


def pose_error_breakdown(gt_poses: np.ndarray, pred_poses: np.ndarray) -> dict[str, object]:
    """The figures of the module docstring for matched (N,4,4) camera-to-world trajectories, N >= 3.

    Returns plain floats, and ``true_rotations`` / ``true_translations`` dicts of t_err, r_err."""
    gt_poses = np.asarray(gt_poses, dtype=np.float64)
    pred_poses = np.asarray(pred_poses, dtype=np.float64)
    if gt_poses.shape != pred_poses.shape or gt_poses.ndim != 3 or gt_poses.shape[1:] != (4, 4):
        raise MgdepthError(
            f"pose breakdown needs two matched (N,4,4) trajectories, got {gt_poses.shape} "
            f"and {pred_poses.shape}"
        )
    if len(gt_poses) < 3:
        raise MgdepthError(f"pose breakdown needs at least 3 poses, got {len(gt_poses)}")
    gt, pred = frame_to_frame(gt_poses), frame_to_frame(pred_poses)
    Rg, Rp, tg, tp = gt[:, :3, :3], pred[:, :3, :3], gt[:, :3, 3], pred[:, :3, 3]
    rg = Rotation.from_matrix(Rg).as_rotvec(degrees=True)
    rp = Rotation.from_matrix(Rp).as_rotvec(degrees=True)
    rel = Rotation.from_matrix(np.swapaxes(Rp, 1, 2) @ Rg).magnitude()
    ng, npred = np.linalg.norm(tg, axis=1), np.linalg.norm(tp, axis=1)
    moving = (ng > 1e-9) & (npred > 1e-12)
    out: dict[str, object] = {
        "rotation_scale": float(np.sum(rp * rg) / np.sum(rg * rg)) if np.any(rg) else float("nan"),
        "rotation_error_deg": float(np.degrees(rel).mean()),
        "true_rotation_deg": float(np.linalg.norm(rg, axis=1).mean()),
        "direction_error_deg": float("nan"),
        "speed_slope": float("nan"),
    }
    if moving.sum() >= 2:
        cos = np.sum(tp[moving] * tg[moving], axis=1) / (npred[moving] * ng[moving])
        out["direction_error_deg"] = float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))
        speed_p = npred[moving] / np.median(npred[moving] / ng[moving])
        dg = ng[moving] - ng[moving].mean()
        if np.any(dg):
            out["speed_slope"] = float(np.sum((speed_p - speed_p.mean()) * dg) / np.sum(dg * dg))
    out["true_rotations"] = _drift(gt_poses, _compose(Rg, tp))
    out["true_translations"] = _drift(gt_poses, _compose(Rp, tg))
    return out
