"""Can the recipe's DepthNet learn the objects at all? The same network, data and steps, trained on the
world's *true* depth instead of the photometric loss.

A diagnostic, not a method (the paper is self-supervised): it separates the two reasons a self-supervised
run predicts cars and poles too far (merged into the background). If DepthNet trained on ground truth for
the same number of steps from the same random initialisation gets the objects right, the network, the data
and the step budget suffice and what is missing is in the self-supervised signal; if it merges them too,
the limit is the network, its resolution or the amount of data.

Loss: Eigen et al.'s scale-invariant log error (lambda 0.85) on every DepthNet output resized to the
full size, over the pixels with ground truth, so the trained depth is, like the self-supervised one, up
to scale; evaluated with median scaling like every other figure. Everything else is the run's: the config
(architecture, size, batch, lr, augmentation, seed), the training snippets' targets, Adam.

    python tools/supervised_probe.py --config bmp --data world64c --out SUP --steps 1500 --keep-every 500 \
        depth_encoder=resnet18 height=64 width=224 max_disparity=100 init_disparity=1.0 seed=1
    python tools/learning_curve.py SUP --data world64c --table      # its copies on the test drive

The copies (``SUP/checkpoints/step_NNNNNNN``) are complete checkpoints (PoseNet, MaskNet and the
discriminator at their random initialisation), so ``mgdepth eval-depth`` and ``tools/learning_curve.py``
read them; PoseNet figures of them mean nothing. Stopped (Ctrl-C), it keeps the copies made so far.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from mgdepth.checkpoint import kept_name
from mgdepth.checkpoint.save import Progress, save_checkpoint
from mgdepth.config import parse_overrides, resolve_config
from mgdepth.data.prepared import SnippetDataset, build_loader, set_loader_epoch
from mgdepth.networks import build_networks


def scale_invariant_log_loss(disps: list[torch.Tensor], gt: torch.Tensor, lam: float = 0.85) -> torch.Tensor:
    """Eigen et al. (2014) per image, averaged over images and DepthNet outputs: mean(d^2) - lam mean(d)^2,
    d = log(pred) - log(gt) over the pixels with gt > 0. ``disps``: (B,1,h,w) each; ``gt`` (B,1,H,W)."""
    valid = (gt > 1e-3).float()
    log_gt = torch.log(gt.clamp_min(1e-3))
    n = valid.sum(dim=(1, 2, 3)).clamp_min(1.0)
    total = 0.0
    for disp in disps:
        disp = F.interpolate(disp, size=gt.shape[-2:], mode="bilinear", align_corners=False)
        d = (-torch.log(disp) - log_gt) * valid  # log depth = -log disparity
        mean = d.sum(dim=(1, 2, 3)) / n
        total = total + ((d**2).sum(dim=(1, 2, 3)) / n - lam * mean**2).mean()
    return total / len(disps)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default="bmp", help="preset whose networks and settings are used")
    parser.add_argument("--data", type=Path, required=True, help="prepared data with depth (the world)")
    parser.add_argument("--out", type=Path, required=True, help="probe folder (checkpoints/, metrics.jsonl)")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--keep-every", type=int, default=500)
    parser.add_argument("overrides", nargs="*", help="config overrides key=value, as for mgdepth train")
    args = parser.parse_args()

    cfg = resolve_config(args.config, parse_overrides(args.overrides))
    torch.manual_seed(cfg.seed)
    nets = build_networks(cfg)
    depth_net = nets.depth
    opt = torch.optim.Adam(depth_net.parameters(), lr=cfg.lr, betas=(cfg.adam_beta1, cfg.adam_beta2))
    data = SnippetDataset(args.data, "train", cfg.height, cfg.width, cfg.sequence_length, augment=cfg.augment,
                          seed=cfg.seed, with_depth=True)
    loader = build_loader(data, cfg.batch_size, shuffle=True, num_workers=0, seed=cfg.seed, drop_last=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "command.txt").write_text(json.dumps(vars(args), default=str) + "\n")
    log = (args.out / "metrics.jsonl").open("a")
    step, epoch, start = 0, 0, time.perf_counter()
    depth_net.train()
    try:
        while step < args.steps:
            set_loader_epoch(loader, epoch)
            for batch in loader:
                loss = scale_invariant_log_loss(depth_net(batch["tgt"]), batch["depth"])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                elapsed = time.perf_counter() - start
                if step % 10 == 0:
                    record = {"split": "train", "step": step, "loss": loss.item(), "time": elapsed}
                    log.write(json.dumps(record) + "\n")
                    log.flush()
                if step % args.keep_every == 0 or step == args.steps:
                    progress = Progress(step=step, epoch=epoch, elapsed_s=elapsed)
                    save_checkpoint(args.out / "checkpoints" / kept_name(step), nets, cfg, progress)
                    print(f"step {step}: loss {loss.item():.4f}, {elapsed:.0f} s", flush=True)
                if step >= args.steps:
                    break
            epoch += 1
    except KeyboardInterrupt:
        print(f"stopped at step {step}; copies so far in {args.out / 'checkpoints'}")


if __name__ == "__main__":
    main()
