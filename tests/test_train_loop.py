"""The training run: losses fall, every Table-1 preset steps, exact resume, signals, NaN guard, CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth.config import TABLE1_PRESETS, resolve_config
from mgdepth.errors import MgdepthError
from tests.helpers import plane_batch, tiny_config, tiny_train_args, write_tiny_dataset

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def datasets(root: Path, cfg):
    from mgdepth.data.prepared import SnippetDataset

    train = SnippetDataset(root, "train", cfg.height, cfg.width, cfg.sequence_length, cfg.augment, cfg.seed)
    val = SnippetDataset(root, "val", cfg.height, cfg.width, cfg.sequence_length, False, cfg.seed)
    return train, val


def weights(path: Path) -> dict[str, torch.Tensor]:
    from mgdepth.checkpoint import read_weights

    return read_weights(path)[0]


# --------------------------------------------------------------------------- the step on its own


@pytest.mark.slow
def test_losses_decrease_on_a_fixed_batch():
    """The full model (bmp) at the paper's learning rate: Eq. (1) falls, and the plain photometric error
    of view synthesis (Eq. (4) in eval mode) falls with it."""
    from mgdepth.networks import build_networks
    from mgdepth.train.step import make_optimizers, train_step, validation_step

    cfg = tiny_config("bmp")
    torch.manual_seed(0)
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    batch = plane_batch()
    before = validation_step(nets, batch, cfg)["photometric"]
    totals = []
    for step in range(24):
        result = train_step(nets, opts, batch, cfg, step)
        assert not result.skipped
        totals.append(result.losses["total"])
    after = validation_step(nets, batch, cfg)["photometric"]
    assert np.mean(totals[-4:]) < 0.6 * np.mean(totals[:4]), totals
    assert after < 0.8 * before, (before, after)


@pytest.mark.parametrize("preset", TABLE1_PRESETS)
def test_every_table1_preset_runs_a_step(preset):
    from mgdepth.networks import build_networks
    from mgdepth.train.step import make_optimizers, train_step

    cfg = tiny_config(preset, num_scales=2)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    before = [p.detach().clone() for p in nets.generator_parameters()]
    result = train_step(nets, opts, plane_batch(), cfg, step=0)
    assert not result.skipped
    assert all(math.isfinite(v) for v in result.losses.values())
    expected = (
        {"rec", "smooth", "total"}
        | ({"scale"} if cfg.use_scale else set())
        | ({"mask"} if cfg.use_mask else set())
        | ({"gan", "disc"} if cfg.use_gan else set())
    )
    assert expected <= set(result.losses), (preset, sorted(result.losses))
    changed = sum(not torch.equal(a, b) for a, b in zip(before, nets.generator_parameters(), strict=True))
    assert changed > 0


# --------------------------------------------------------------------------- data order


def test_epoch_sampler_skips_exactly_the_consumed_batches_and_shards():
    from mgdepth.train.batches import EpochBatchSampler

    full = EpochBatchSampler(10, batch_size=3, steps=5, seed=7)  # 15 > 10 items: two permutations
    full.set_epoch(2)
    batches = list(full)
    assert len(batches) == 5 and all(len(b) == 3 for b in batches)
    assert sorted(sum(batches, [])[:10]) == list(range(10))  # the first pass is a permutation
    resumed = EpochBatchSampler(10, batch_size=3, steps=5, seed=7)
    resumed.set_epoch(2, start=3)
    assert list(resumed) == batches[3:] and len(resumed) == 2
    other_epoch = EpochBatchSampler(10, batch_size=3, steps=5, seed=7)
    other_epoch.set_epoch(3)
    assert list(other_epoch) != batches
    ranks = [EpochBatchSampler(12, 2, 3, seed=1, rank=r, world_size=2) for r in range(2)]
    shards = [list(s) for s in ranks]
    for b in range(3):
        assert not set(shards[0][b]) & set(shards[1][b])
    assert sorted(sum(shards[0] + shards[1], [])) == list(range(12))


def test_steps_per_epoch_refuses_a_dataset_smaller_than_a_batch():
    from mgdepth.train.batches import steps_per_epoch

    cfg = tiny_config(batch_size=4)
    assert steps_per_epoch(9, cfg) == 2
    assert steps_per_epoch(9, tiny_config(batch_size=4, epoch_size=7)) == 7
    with pytest.raises(MgdepthError, match="fewer than one batch"):
        steps_per_epoch(5, cfg, world_size=2)


# --------------------------------------------------------------------------- full runs in process


@pytest.mark.slow
def test_resume_ends_with_the_same_weights_as_an_uninterrupted_run(tmp_path):
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(epochs=2, epoch_size=2, augment=True, num_scales=2)
    train, val = datasets(data, cfg)
    whole = run_training(cfg, tmp_path / "whole", train, val, progress_bar=False)
    assert whole.progress.step == 4 and whole.stop_reason == "finished"

    # Stopped after the first batch of epoch 0, resumed: skips that batch, crosses the epoch boundary.
    part = run_training(
        cfg.__class__(**{**cfg.to_dict(), "max_steps": 1}), tmp_path / "split", train, val, progress_bar=False
    )
    assert part.stop_reason == "max_steps" and (part.progress.step, part.progress.batch_in_epoch) == (1, 1)
    rest = run_training(cfg, tmp_path / "split", train, val, resume=True, progress_bar=False)
    assert rest.progress.step == 4 and rest.progress.epoch == 2

    a, b = weights(whole.last), weights(rest.last)
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, different[:5]
    # The same validations happened at the epoch ends, and the metrics file has no repeated steps.
    lines = [json.loads(x) for x in (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()]
    steps = [x["step"] for x in lines if x["split"] == "train"]
    assert steps == list(range(1, 5))
    whole_lines = map(json.loads, (tmp_path / "whole" / "metrics.jsonl").read_text().splitlines())
    val_whole = [x["metrics"] for x in whole_lines if x["split"] == "val"]
    assert val_whole == [x["metrics"] for x in lines if x["split"] == "val"] and len(val_whole) == 2


def test_keep_every_keeps_a_complete_copy_every_n_steps_across_a_resume(tmp_path, monkeypatch, capsys):
    import shutil
    from types import SimpleNamespace

    from mgdepth.checkpoint import checkpoint_bytes, kept_checkpoints, read_manifest, recover_checkpoints
    from mgdepth.networks import build_networks
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(epochs=2, epoch_size=3, num_scales=1, keep_every=2, max_steps=3)
    train, val = datasets(data, cfg)
    # A disk without room for last, best, a save in progress and the one kept copy is said at the start.
    one = checkpoint_bytes(build_networks(cfg))
    monkeypatch.setattr(shutil, "disk_usage", lambda path: SimpleNamespace(free=3 * one))
    run_training(cfg, tmp_path / "run", train, val, progress_bar=False)
    monkeypatch.undo()
    assert "may need" in capsys.readouterr().err
    folder = tmp_path / "run" / "checkpoints"
    assert [step for step, _ in kept_checkpoints(folder)] == [2]
    written = sum(f.stat().st_size for f in (folder / "last").iterdir())
    assert 0.9 < one / written < 1.1, (one, written)  # the estimate the warning uses
    # resumed to the end: steps 4 and 6 kept as well (6 is the last step of the second epoch)
    done = run_training(cfg.__class__(**{**cfg.to_dict(), "max_steps": 0}), tmp_path / "run", train, val,
                        resume=True, progress_bar=False)  # fmt: skip
    assert "may need" not in capsys.readouterr().err  # this disk has room
    kept = kept_checkpoints(folder)
    assert [step for step, _ in kept] == [2, 4, 6]
    assert [read_manifest(path)["step"] for _, path in kept] == [2, 4, 6]
    assert [path.name for _, path in kept] == ["step_0000002", "step_0000004", "step_0000006"]
    final, middle = weights(kept[-1][1]), weights(kept[1][1])
    last = weights(done.last)
    assert all(torch.equal(final[k], last[k]) for k in last)
    assert any(not torch.equal(middle[k], last[k]) for k in last)  # a copy, not a link to the live last
    # a copy killed half-way leaves a temporary: the next recovery removes it and keeps the others
    (folder / ".step_0000008.tmp-1-0a1b2c3d").mkdir()
    recover_checkpoints(folder)
    assert not (folder / ".step_0000008.tmp-1-0a1b2c3d").exists()
    assert [step for step, _ in kept_checkpoints(folder)] == [2, 4, 6]


class _NaNDataset(torch.utils.data.Dataset):
    """Wraps a dataset and poisons every target image with NaN."""

    def __init__(self, base):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i):
        item = dict(self.base[i])
        item["tgt"] = torch.full_like(item["tgt"], float("nan"))
        return item


def test_nan_guard_counts_skipped_steps_and_stops_with_a_clear_error(tmp_path):
    from mgdepth.checkpoint import load_networks
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data", frames=5)
    cfg = tiny_config("basic", epochs=5, epoch_size=2, max_bad_steps=2, num_scales=1)
    train, val = datasets(data, cfg)
    with pytest.raises(MgdepthError, match="non-finite") as err:
        run_training(cfg, tmp_path / "run", _NaNDataset(train), val, progress_bar=False)
    assert "max_bad_steps=2" in str(err.value)
    events = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    skipped = [e for e in events if e.get("event") == "skipped_step"]
    assert [e["bad_steps"] for e in skipped] == [1, 2, 3]
    nets, _ = load_networks(tmp_path / "run")
    assert all(torch.isfinite(p).all() for p in nets.depth.parameters())


def test_static_textureless_frames_do_not_crash(tmp_path):
    from mgdepth.checkpoint import load_networks
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data", frames=4, static=True)
    cfg = tiny_config("bmp", epochs=1, epoch_size=2, num_scales=2)
    train, val = datasets(data, cfg)
    result = run_training(cfg, tmp_path / "run", train, val, progress_bar=False)
    assert result.progress.step == 2 and result.progress.bad_steps <= 2
    nets, _ = load_networks(result.last)
    assert all(torch.isfinite(p).all() for p in nets.depth.parameters())


def test_validation_picks_photometric_without_ground_truth():
    from mgdepth.train.loop import chosen_metric

    cfg = tiny_config(best_metric="abs_rel")
    assert chosen_metric(cfg, {"photometric": 0.1, "abs_rel": 0.2}) == "abs_rel"
    assert chosen_metric(cfg, {"photometric": 0.1}) == "photometric"


# --------------------------------------------------------------------------- the command line


def _cli(*args: str, env_extra: dict | None = None, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env_extra or {})}
    return subprocess.run(
        [sys.executable, "-m", "mgdepth.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
        **kw,
    )


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("batch_sise=4", "batch_sise"),
        ("batch_size=four", "batch_size"),
        ("height=33", "height"),
        ("lr", "lr"),
    ],
)
def test_cli_refuses_a_bad_config_key_or_value(tmp_path, capsys, override, named):
    from mgdepth.cli import main

    code = main(["train", "--out", str(tmp_path / "run"), override])
    err = capsys.readouterr().err
    assert code == 2, err
    assert named in err and "Traceback" not in err and err.startswith("mgdepth train: error:")
    assert not (tmp_path / "run").exists()


def test_cli_lists_presets_and_keys(capsys):
    from mgdepth.cli import main

    assert main(["train", "--list-presets"]) == 0
    out = capsys.readouterr().out
    assert all(p in out for p in TABLE1_PRESETS)
    assert main(["train", "--list-keys"]) == 0
    out = capsys.readouterr().out
    assert "max_bad_steps" in out and "NaN/Inf" in out and "gamma" in out


@pytest.mark.slow
def test_cli_run_folder_resume_and_init_from(tmp_path, capsys):
    from mgdepth.checkpoint import load_networks, read_weights
    from mgdepth.cli import main
    from mgdepth.config import load_config_file

    data = write_tiny_dataset(tmp_path / "data")
    run = tmp_path / "run"
    args = [
        "train",
        "--config",
        "bmp",
        "--data",
        str(data),
        "--out",
        str(run),
        "--no-progress",
        *tiny_train_args(),
        "epochs=1",
        "epoch_size=2",
        "image_log_every=2",
        "num_scales=2",
    ]
    assert main(args) == 0, capsys.readouterr().err
    cfg = load_config_file(run / "config.yaml")
    assert (cfg.height, cfg.width, cfg.epoch_size, cfg.num_scales) == (32, 64, 2, 2)
    command = (run / "command.txt").read_text()
    assert "--out" in command and "epoch_size=2" in command
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    train_lines = [x for x in lines if x["split"] == "train"]
    assert [x["step"] for x in train_lines] == [1, 2]
    assert {"losses", "lr", "time", "samples_per_s", "epoch"} <= set(train_lines[0])
    assert any(x["split"] == "val" and "abs_rel" in x["metrics"] for x in lines)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    assert {"train/total", "train/rec", "train/lr", "val/abs_rel"} <= set(events.Tags()["scalars"])
    pictures = {"target", "disparity", "mask", "synthesized", "disc_real", "disc_fake"}
    assert {f"images/{name}" for name in pictures} <= set(events.Tags()["images"])
    assert {p.name for p in (run / "checkpoints").iterdir()} == {"last", "best"}
    nets, stored = load_networks(run)  # the best checkpoint
    assert stored == cfg and nets.disc is not None
    # The same folder cannot be started twice; it can be resumed with more epochs.
    capsys.readouterr()
    assert main(args) == 2 and "--resume" in capsys.readouterr().err
    assert main(["train", "--resume", str(run), "--no-progress", "epochs=2"]) == 0, capsys.readouterr().err
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines if x["split"] == "train"] == [1, 2, 3, 4]
    assert len((run / "command.txt").read_text().splitlines()) == 2
    # Fine-tuning from the run's depth network only, with another discriminator size.
    tuned = tmp_path / "tuned"
    ft = [
        "train",
        "--data",
        str(data),
        "--out",
        str(tuned),
        "--no-progress",
        "--init-from",
        str(run),
        *tiny_train_args(),
        "epochs=1",
        "epoch_size=1",
        "num_scales=2",
        "disc_base_channels=4",
        "lr=0",
        "finetune_lr=config",  # the config's lr 0, not the run's last one
    ]
    # All networks from a checkpoint of another architecture: refused, naming the differing key.
    capsys.readouterr()
    assert main(ft) == 2
    err = capsys.readouterr().err
    assert "disc_base_channels: checkpoint 8, this run 4" in err and "Traceback" not in err
    assert main([*ft, "--init-modules", "depth,pose"]) == 0, capsys.readouterr().err
    source, target = (
        read_weights(run / "checkpoints" / "last")[0],
        read_weights(tuned / "checkpoints" / "last")[0],
    )
    params = [
        k
        for k in source
        if k.startswith(("depth.", "pose.")) and "running" not in k and "num_batches" not in k
    ]
    assert params and all(torch.equal(source[k], target[k]) for k in params)  # lr=0 keeps them as loaded


def test_stop_request_flags_the_first_signal_and_interrupts_on_the_second():
    from mgdepth.train.loop import EXIT_CODES, StopRequest

    before = signal.getsignal(signal.SIGINT)
    with StopRequest() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before
    assert (EXIT_CODES[signal.SIGINT], EXIT_CODES[signal.SIGTERM]) == (130, 143)


@pytest.mark.slow
def test_sigterm_to_the_process_group_saves_a_loadable_last_and_exits_143(tmp_path):
    """As a scheduler stops a job: SIGTERM to the trainer and its DataLoader worker."""
    from mgdepth.checkpoint import load_networks, load_training_state, resolve_checkpoint

    data = write_tiny_dataset(tmp_path / "data")
    run = tmp_path / "run"
    command = [sys.executable, "-m", "mgdepth.cli", "train", "--data", str(data), "--out", str(run)]
    command += [
        "--no-progress",
        *tiny_train_args(),
        "epochs=1000",
        "num_scales=1",
        "val_batches=0",
        "num_workers=1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        command,
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    metrics = run / "metrics.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and metrics.read_text().count("\n") >= 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "stopped by signal" in err
    last = resolve_checkpoint(run)
    assert last.name == "last"
    nets, cfg = load_networks(last)
    state = load_training_state(last)
    assert state["progress"]["step"] >= 2 and cfg.epochs == 1000
    assert all(torch.isfinite(p).all() for p in nets.pose.parameters())


def test_init_from_takes_the_networks_both_sides_have(tmp_path, capsys):
    from mgdepth import checkpoint as ckpt
    from mgdepth.networks import build_networks
    from mgdepth.train.ddp import DistContext
    from mgdepth.train.loop import _init_weights

    small = tiny_config("bmp", use_gan=False, num_scales=2)  # no discriminator
    torch.manual_seed(1)
    source = build_networks(small)
    folder = ckpt.save_checkpoint(tmp_path / "cs" / "checkpoints" / "last", source, small, ckpt.Progress())
    full = tiny_config("bmp", num_scales=2)
    torch.manual_seed(2)
    target = build_networks(full)
    disc_before = [p.clone() for p in target.disc.parameters()]
    _init_weights(target, full, tmp_path / "cs", None, DistContext())
    assert "no disc" in capsys.readouterr().err
    for a, b in zip(source.depth.state_dict().values(), target.depth.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert all(torch.equal(a, b) for a, b in zip(disc_before, target.disc.parameters(), strict=True))
    with pytest.raises(MgdepthError, match="has no disc weights"):
        _init_weights(target, full, folder, ["disc"], DistContext())


def test_resume_applies_an_overridden_learning_rate(tmp_path):
    from mgdepth.checkpoint import load_training_state
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(epochs=1, epoch_size=2, num_scales=1, max_steps=1)
    train, val = datasets(data, cfg)
    run_training(cfg, tmp_path / "run", train, val, progress_bar=False)
    faster = cfg.__class__(**{**cfg.to_dict(), "max_steps": 2, "lr": 1e-3, "disc_lr": 3e-3})
    done = run_training(faster, tmp_path / "run", train, val, resume=True, progress_bar=False)
    state = load_training_state(done.last)
    assert [g["lr"] for g in state["optimizers"]["gen"]["param_groups"]] == [1e-3]
    assert [g["lr"] for g in state["optimizers"]["disc"]["param_groups"]] == [3e-3]


def test_training_snippets_carry_no_ground_truth_but_validation_does(tmp_path):
    from mgdepth.train.batches import build_datasets

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(augment=False)
    train, val = build_datasets(cfg, data)
    assert not bool(train[0]["has_depth"]) and float(train[0]["depth"].abs().sum()) == 0.0
    assert bool(val[0]["has_depth"]) and float(val[0]["depth"].mean()) == pytest.approx(10.0)
    probe, _ = build_datasets(cfg, data, train_depth=True)
    assert bool(probe[0]["has_depth"])


def test_learning_rates_drop_once_at_lr_drop_step():
    from mgdepth.train.step import learning_rates

    cfg = tiny_config(lr=2e-4, disc_lr=1e-4, lr_drop_step=3, lr_drop_factor=0.25)
    assert [learning_rates(cfg, step) for step in (0, 2)] == [(2e-4, 1e-4)] * 2
    assert [learning_rates(cfg, step) for step in (3, 10_000)] == [(5e-5, 2.5e-5)] * 2
    constant = tiny_config(lr=2e-4, disc_lr=1e-4)  # lr_drop_step=0: the paper's constant rate
    assert learning_rates(constant, 10**6) == (2e-4, 1e-4)
    with pytest.raises(MgdepthError, match="lr_drop_factor"):
        tiny_config(lr_drop_factor=0.0)


def test_learning_rates_ramp_up_over_lr_warmup_steps():
    from mgdepth.train.step import learning_rates

    cfg = tiny_config(lr=2e-4, disc_lr=1e-4, lr_warmup_steps=4)
    rates = [learning_rates(cfg, step) for step in range(6)]
    np.testing.assert_allclose(rates[:4], [(5e-5, 2.5e-5), (1e-4, 5e-5), (1.5e-4, 7.5e-5), (2e-4, 1e-4)])
    assert rates[4] == rates[5] == (2e-4, 1e-4)
    both = tiny_config(lr=2e-4, disc_lr=1e-4, lr_warmup_steps=4, lr_drop_step=2, lr_drop_factor=0.5)
    assert learning_rates(both, 2) == pytest.approx((2e-4 * 0.5 * 3 / 4, 1e-4 * 0.5 * 3 / 4))
    with pytest.raises(MgdepthError, match="lr_warmup_steps"):
        tiny_config(lr_warmup_steps=-1)


def test_training_and_resume_follow_the_lr_drop(tmp_path):
    from mgdepth.checkpoint import load_training_state
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(epochs=1, epoch_size=4, num_scales=1, max_steps=1, log_every=1, lr_drop_step=2)
    train, val = datasets(data, cfg)
    first = run_training(cfg, tmp_path / "run", train, val, progress_bar=False)
    state = load_training_state(first.last)
    assert [g["lr"] for g in state["optimizers"]["gen"]["param_groups"]] == [cfg.lr]
    more = cfg.__class__(**{**cfg.to_dict(), "max_steps": 3})
    done = run_training(more, tmp_path / "run", train, val, resume=True, progress_bar=False)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    logged = {x["step"]: x["lr"] for x in lines if x["split"] == "train"}
    # the lr logged at step n is the one step n ran with (steps 1 and 2 before the drop, step 3 after it)
    assert logged == {1: cfg.lr, 2: cfg.lr, 3: pytest.approx(cfg.lr * cfg.lr_drop_factor)}
    state = load_training_state(done.last)
    assert state["optimizers"]["disc"]["param_groups"][0]["lr"] == pytest.approx(cfg.disc_lr * 0.25)


def test_fine_tuning_validates_the_start_so_best_is_never_worse(tmp_path):
    from mgdepth.checkpoint import read_manifest
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config(epochs=1, epoch_size=2, num_scales=1, max_steps=2)
    train, val = datasets(data, cfg)
    start = run_training(cfg, tmp_path / "start", train, val, progress_bar=False)
    # fine-tuning cannot improve: the config's lr 0 (finetune_lr=config), no warm-up
    frozen = cfg.__class__(**{**cfg.to_dict(), "lr": 0.0, "disc_lr": 0.0, "finetune_lr": "config"})
    tuned = run_training(frozen, tmp_path / "tuned", train, val, init_from=start.last, progress_bar=False)
    lines = [json.loads(x) for x in (tmp_path / "tuned" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines if x["split"] == "val"] == [0, 2]
    assert read_manifest(tuned.best)["step"] == 0  # the later, equal value does not replace it
    plain = run_training(cfg, tmp_path / "plain", train, val, progress_bar=False)
    assert read_manifest(plain.best)["step"] == 2  # no starting validation without init_from


def test_fixed_validation_draw_keeps_the_same_batches_every_epoch():
    from mgdepth.train.batches import validation_batches

    fresh = resolve_config("cpu-small", ["val_batches=3"])
    fixed = resolve_config("cpu-small", ["val_batches=3", "val_draw=fixed"])
    assert validation_batches(100, fresh, 1) != validation_batches(100, fresh, 2)
    assert validation_batches(100, fixed, 1) == validation_batches(100, fixed, 2)
    assert validation_batches(100, fixed, 5) == validation_batches(100, fixed, 0)


def test_training_warns_when_bf16_would_be_emulated(monkeypatch, capsys):
    """amp=bf16 on a CPU without bf16 units runs, but the user is told it is ~20x slower there."""
    import torch

    import mgdepth.perf
    from mgdepth.config import resolve_config
    from mgdepth.train.loop import _warn_slow_bf16

    cpu = torch.device("cpu")
    monkeypatch.setattr(mgdepth.perf, "fast_bf16", lambda device, cpuinfo=None: False)
    _warn_slow_bf16(resolve_config("bmp", {"amp": "bf16"}), cpu)
    assert "amp=none" in capsys.readouterr().err
    _warn_slow_bf16(resolve_config("bmp", {"amp": "none"}), cpu)
    monkeypatch.setattr(mgdepth.perf, "fast_bf16", lambda device, cpuinfo=None: True)
    _warn_slow_bf16(resolve_config("bmp", {"amp": "bf16"}), cpu)
    assert capsys.readouterr().err == ""


def test_the_end_of_a_run_names_the_limit_to_raise_on_resume():
    # A resumed run at its recipe's end trains nothing: the line must say which key stopped it.
    from mgdepth.checkpoint import Progress
    from mgdepth.train.loop import TrainResult
    from mgdepth.train.session import summary_line

    cfg = resolve_config("shipped", ["max_steps=6000"])
    done = Progress(step=6000, epoch=cfg.epochs)
    finished = summary_line(TrainResult(done, "finished", 0, Path("run/last"), None), cfg)
    assert finished.startswith(f"finished at step 6000 (epoch {cfg.epochs})")
    hint = f"epochs={cfg.epochs} is reached: to train on, --resume it with a larger epochs= (and max_steps=)"
    assert hint in finished
    capped = summary_line(TrainResult(done, "max_steps", 0, Path("run/last"), None), cfg)
    assert "max_steps=6000 is reached" in capped and "larger max_steps=" in capped
    further = resolve_config("shipped", ["max_steps=9000"])  # max_steps is not what stopped it
    assert "(and max_steps=)" not in summary_line(TrainResult(done, "finished", 0, Path("l"), None), further)
    signalled = summary_line(TrainResult(done, "signal", 0, Path("run/last"), None), cfg)
    assert "is reached" not in signalled
