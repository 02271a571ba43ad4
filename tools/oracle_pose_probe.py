"""Diagnostic: train with the *true* relative poses in place of PoseNet's, to separate pose from depth.

If DepthNet learns object depth with the true poses but not with PoseNet's, the pose regression is what
holds the depth back (docs/training.md, "Diagnosis"). Needs prepared data with poses.txt and depth
(the built-in world). Prints held-out (val split) abs rel, overall and on objects, every --every steps.

    python tools/oracle_pose_probe.py --data DIR --config sc-sfmlearner --steps 1500 key=value ...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from mgdepth.config import resolve_config
from mgdepth.data.classes import CLASS_GROUPS
from mgdepth.evaluation.depth import evaluate_depth_pair
from mgdepth.evaluation.depth_classes import evaluate_depth_by_class
from mgdepth.geometry import mat_to_pose_vec
from mgdepth.networks import build_networks
from mgdepth.train.batches import build_datasets
from mgdepth.train.step import Precision, make_optimizers, train_step


class OraclePose(torch.nn.Module):
    """PoseMaskNet whose poses are replaced by the ones set in ``self.poses`` (its masks are kept)."""

    def __init__(self, real: torch.nn.Module) -> None:
        super().__init__()
        self.real = real
        self.poses: torch.Tensor | None = None

    def forward(self, tgt, srcs):
        _, masks = self.real(tgt, srcs)
        return self.poses.to(tgt.dtype), masks


def true_poses(dataset, index: torch.Tensor, rotation_mode: str) -> torch.Tensor:
    """(B,S,6) T_target->source from the scenes' camera-to-world poses."""
    out = []
    k = dataset.sequence_length // 2
    for i in index.tolist():
        scene = dataset.scenes[int(dataset.snippet_scene[i])]
        start = int(dataset.snippet_start[i])
        P = scene.poses[start : start + dataset.sequence_length]
        rel = [np.linalg.inv(P[j]) @ P[k] for j in range(dataset.sequence_length) if j != k]
        out.append(torch.as_tensor(np.stack(rel), dtype=torch.float32))
    return mat_to_pose_vec(torch.stack(out), rotation_mode)


@torch.no_grad()
def held_out(nets, dataset, n: int = 48) -> dict[str, float]:
    nets.eval()
    idx = np.linspace(0, len(dataset) - 1, n).round().astype(int)
    preds, gts, cls, per = [], [], [], []
    for i in idx:
        item = dataset[int(i)]
        depth = 1.0 / nets.depth(item["tgt"][None])[0][0, 0].float().numpy()
        gt = item["depth"][0].numpy()
        preds.append(depth)
        gts.append(gt)
        cls.append(item["classes"][0].numpy())
        per.append(evaluate_depth_pair(depth, gt, protocol="generic")["abs_rel"])
    objects = evaluate_depth_by_class(preds, gts, cls, {"objects": CLASS_GROUPS["objects"]})
    return {"abs_rel": float(np.mean(per)), "abs_rel_objects": objects["objects"]["abs_rel"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--config", default="sc-sfmlearner")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--network-poses", action="store_true", help="PoseNet's poses (the control run)")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    cfg = resolve_config(args.config, ["augment=false", *args.overrides])  # a flip would change the pose
    torch.manual_seed(cfg.seed)
    train, val = build_datasets(cfg, args.data, train_depth=True)
    train_eval = train  # not augmented here, so it yields ground truth and classes
    nets = build_networks(cfg)
    oracle = None
    if not args.network_poses:
        oracle = OraclePose(nets.pose)
        nets.pose = oracle
    opts = make_optimizers(nets, cfg)
    precision = Precision.create(torch.device("cpu"), cfg.amp)
    loader = torch.utils.data.DataLoader(train, batch_size=cfg.batch_size, shuffle=True, num_workers=1,
                                         drop_last=True, persistent_workers=True)
    step, start = 0, time.monotonic()
    while step < args.steps:
        for batch in loader:
            if oracle is not None:
                oracle.poses = true_poses(train, batch["index"], cfg.rotation_mode)
            result = train_step(nets, opts, batch, cfg, step, precision)
            step += 1
            if step % args.every == 0 or step == args.steps:
                metrics = held_out(nets, val)
                seen = held_out(nets, train_eval)
                elapsed = time.monotonic() - start
                print(
                    f"step {step} {elapsed:.0f}s rec {result.losses['rec']:.4f} "
                    f"held-out abs_rel {metrics['abs_rel']:.4f} objects {metrics['abs_rel_objects']:.4f} | "
                    f"training frames {seen['abs_rel']:.4f} objects {seen['abs_rel_objects']:.4f}",
                    flush=True,
                )
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
