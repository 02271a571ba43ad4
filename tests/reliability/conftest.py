"""Fixtures of the reliability tables: the shared inputs, built once per session."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="session")
def shared(tmp_path_factory) -> dict:
    """Built once: a tiny prepared dataset, a tiny checkpoint of the real networks, and a run folder."""
    import yaml

    from mgdepth import checkpoint as ckpt
    from mgdepth.io import atomic_write_json
    from mgdepth.networks import build_networks
    from tests.helpers import tiny_config, write_tiny_dataset

    base = tmp_path_factory.mktemp("reliability")
    data = write_tiny_dataset(base / "data", train_scenes=2, frames=6, val_scenes=1)
    cfg = tiny_config(num_scales=1)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    run = base / "run"
    state = {"optimizers": {}, "schedulers": {}, "scaler": None, "rng": [ckpt.capture_rng_state()]}
    ckpt.save_checkpoint(run / ckpt.CHECKPOINTS_DIR / ckpt.LAST, nets, cfg, ckpt.Progress(step=1), state)
    (run / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    # As `mgdepth train` writes it, so a resume that rewrites it unchanged leaves the same bytes.
    atomic_write_json(run / "run.json", {"data": str(data.resolve()), "world": False})
    (run / "command.txt").write_text("mgdepth train\n")
    return {"data": data, "run": run, "checkpoint": run / ckpt.CHECKPOINTS_DIR / ckpt.LAST, "cfg": cfg}
