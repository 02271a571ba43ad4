"""What the training loop iterates: the datasets of a run, the order of its batches (identical for any
worker count, resumable mid-epoch, split across DDP ranks), the validation draw and the DataLoader."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from mgdepth.config import Config
from mgdepth.data.prepared import SnippetDataset
from mgdepth.errors import MgdepthError

VAL_STREAM = 0x7A1  # separates the validation draw from the training order of the same epoch


def build_datasets(cfg: Config, data: Path, train_depth: bool = False):
    """The training snippets (augmented) and, when the run validates and ``val.txt`` exists, the
    validation snippets of a prepared folder. Both skip unreadable frames when ``skip_bad_frames``.
    Training never reads ground truth (the method is self-supervised); ``train_depth`` loads it for
    probes that compare against it."""
    common = dict(height=cfg.height, width=cfg.width, sequence_length=cfg.sequence_length, seed=cfg.seed,
                  skip_unreadable=cfg.skip_bad_frames, frame_stride=cfg.frame_stride)  # fmt: skip
    train_set = SnippetDataset(data, "train", augment=cfg.augment, with_depth=train_depth, **common)
    val_set = None
    if cfg.val_batches > 0 and (Path(data) / "val.txt").is_file():
        val_set = SnippetDataset(data, "val", augment=False, **common)
    return train_set, val_set


def _worker_init(worker_id: int) -> None:
    # Workers leave signals to the main process, which stops cleanly and shuts them down; a worker
    # killed by a group-wide SIGTERM would otherwise abort the step in flight.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


# --------------------------------------------------------------------------- data order


def steps_per_epoch(num_items: int, cfg: Config, world_size: int = 1) -> int:
    """``cfg.epoch_size`` if set, else one pass over the snippets in whole global batches."""
    global_batch = cfg.batch_size * world_size
    if cfg.epoch_size > 0:
        if num_items < 1:
            raise MgdepthError("the training split has no snippets; prepare data first.")
        return cfg.epoch_size
    steps = num_items // global_batch
    if steps < 1:
        raise MgdepthError(
            f"the training split has {num_items} snippets, fewer than one batch of {global_batch} "
            f"(batch_size={cfg.batch_size} x {world_size} process(es)); lower batch_size or prepare more "
            "frames."
        )
    return steps


class EpochBatchSampler(torch.utils.data.Sampler):
    """Batches of one epoch for one rank: the epoch's index stream is permutations of the dataset drawn
    from ``default_rng([seed, epoch])`` (more than one pass when ``epoch_size`` asks for it); global batch
    ``b`` is stream[b*B*W:(b+1)*B*W] and rank r takes every W-th index of it, as DistributedSampler
    shards. ``set_epoch(epoch, start)`` skips the first ``start`` batches (resume)."""

    def __init__(
        self, num_items: int, batch_size: int, steps: int, seed: int, rank: int = 0, world_size: int = 1
    ) -> None:
        self.num_items, self.batch_size, self.steps = num_items, batch_size, steps
        self.seed, self.rank, self.world_size = seed, rank, world_size
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def epoch_stream(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, self.epoch])
        need = self.steps * self.batch_size * self.world_size
        parts, have = [], 0
        while have < need:
            parts.append(rng.permutation(self.num_items))
            have += self.num_items
        return np.concatenate(parts)[:need]

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __iter__(self) -> Iterator[list[int]]:
        stream = self.epoch_stream()
        global_batch = self.batch_size * self.world_size
        for b in range(self.start, self.steps):
            chunk = stream[b * global_batch : (b + 1) * global_batch]
            yield [int(i) for i in chunk[self.rank :: self.world_size]]


def validation_batches(num_items: int, cfg: Config, epoch: int) -> list[list[int]]:
    """``cfg.val_batches`` random batches of the validation split (the paper: 10 per epoch), drawn anew
    each epoch or, with ``val_draw=fixed``, the same every epoch so that rounds compare like with like."""
    count = min(num_items, cfg.val_batches * cfg.batch_size)
    rng = np.random.default_rng([cfg.seed, epoch if cfg.val_draw == "epoch" else 0, VAL_STREAM])
    chosen = rng.choice(num_items, size=count, replace=False)
    return [[int(i) for i in chosen[s : s + cfg.batch_size]] for s in range(0, count, cfg.batch_size)]


def _loader(dataset, batch_sampler, cfg: Config, device: torch.device, persistent: bool):

    workers = cfg.num_workers
    return DataLoader(
        dataset,
        batch_sampler=batch_sampler,
        num_workers=workers,
        pin_memory=device.type == "cuda",
        persistent_workers=persistent and workers > 0,
        worker_init_fn=_worker_init if workers > 0 else None,
        generator=torch.Generator(),  # keeps the loader's base-seed draw off the global RNG (exact resume)
    )


def to_device(
    batch: dict[str, torch.Tensor], device: torch.device, channels_last: bool
) -> dict[str, torch.Tensor]:
    out = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    if channels_last:
        out["tgt"] = out["tgt"].contiguous(memory_format=torch.channels_last)
    return out
