"""A camera trajectory from PoseNet's snippet outputs, in numpy: the frame-to-frame transforms that every
snippet's ``T_target->source`` gives (combined where two snippets see the same pair, see
:mod:`mgdepth.api`), chained into camera-to-world poses with no per-snippet rescaling."""

from __future__ import annotations

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.poses.se3 import average_rigid, rigid_inverse

COMBINE_MODES = ("average", "forward")


def combine_snippet_transforms(snippets: np.ndarray, combine: str = "average") -> np.ndarray:
    """Consecutive transforms T_{i->i+1} (N-1,4,4) from the PoseNet outputs of every snippet.

    ``snippets[j]`` (S,4,4) holds ``T_{c->c+k}`` of the snippet centred at ``c = j + S//2`` for the
    offsets ``k = -S/2..-1, 1..S/2`` in that order (the network's source order), so N = len + S.
    Pair (i, i+1) is estimated from a snippet centred at c that contains both frames as
    ``T_{c->i+1} @ inv(T_{c->i})`` (with T_{c->c} = I): c = i is the forward estimate, c = i+1 the
    inverted backward one. ``average`` averages those two where both exist, ``forward`` prefers c = i;
    a pair with neither (the ends, and 5-frame snippets) uses the nearest snippet.
    """
    if combine not in COMBINE_MODES:
        raise MgdepthError(f"combine={combine!r} is unknown; choose one of {', '.join(COMBINE_MODES)}")
    snippets = np.asarray(snippets, dtype=np.float64)
    if snippets.ndim != 4 or snippets.shape[2:] != (4, 4) or snippets.shape[1] % 2 or not len(snippets):
        raise MgdepthError(
            f"snippet transforms must be (C, S, 4, 4) with S even and C >= 1, got {snippets.shape}"
        )
    count, sources = snippets.shape[:2]
    half = sources // 2
    n = count + sources  # frames
    eye = np.tile(np.eye(4), (count, 1, 1))
    # offsets[c_index][k + half] = T_{c -> c+k} for k = -half..half
    offsets = np.concatenate([snippets[:, :half], eye[:, None], snippets[:, half:]], axis=1)
    first, last = half, n - 1 - half  # valid snippet centres

    def estimate(pairs: np.ndarray, centres: np.ndarray) -> np.ndarray:
        rows = centres - half
        to_next = offsets[rows, pairs + 1 - centres + half]
        to_this = offsets[rows, pairs - centres + half]
        return to_next @ rigid_inverse(to_this)

    pairs = np.arange(n - 1)
    has_fwd = (pairs >= first) & (pairs <= last)
    has_bwd = (pairs + 1 >= first) & (pairs + 1 <= last)
    nearest = np.clip(pairs, first, last)
    out = estimate(pairs, np.where(has_fwd, pairs, np.where(has_bwd, pairs + 1, nearest)))
    if combine == "average":
        both = np.flatnonzero(has_fwd & has_bwd)
        if both.size:
            out[both] = average_rigid(out[both], estimate(both, both + 1))
    return out


def chain_relative_poses(relative: np.ndarray) -> np.ndarray:
    """Camera-to-world poses (N,4,4) from T_{i->i+1} (N-1,4,4): P_0 = I, P_{i+1} = P_i @ inv(T_{i->i+1})."""
    relative = np.asarray(relative, dtype=np.float64)
    poses = np.tile(np.eye(4), (len(relative) + 1, 1, 1))
    steps = rigid_inverse(relative)
    for i, step in enumerate(steps):
        poses[i + 1] = poses[i] @ step
    return poses
