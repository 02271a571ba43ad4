"""A fine-tune (``--init-from``) starts where the model is: the lr its run ended with (recorded, or derived
from its config), a converted peer's published lr, or the one given; a warm-up; Adam's state only when
asked for and present (mgdepth.train.finetune)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mgdepth.config import learning_rates, resolve_config
from mgdepth.errors import MgdepthError
from mgdepth.train.finetune import plan_finetune
from tests.helpers import tiny_config, write_tiny_dataset

SHIPPED_RUN = "shipped"  # the shipped model's recipe: lr 2e-4, x 0.25 from step 5,000 of 6,000


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def metadata(cfg, step: int, **extra: str) -> dict[str, str]:
    """A checkpoint's weights metadata as mgdepth writes it."""
    return {"format": "mgdepth-checkpoint", "config": json.dumps(cfg.to_dict()), "step": str(step), **extra}


def plan(overrides: list[str], meta: dict[str, str], total: int = 1000, source: Path = Path("ckpt")):
    return plan_finetune(resolve_config("shipped", overrides), source, meta, total)


def test_the_shipped_asset_fine_tunes_at_the_lr_its_run_ended_with():
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.checkpoint import read_weights

    source = shipped_checkpoint()
    _, meta = read_weights(source)
    chosen = plan_finetune(resolve_config("shipped"), source, meta, 1000)
    # recorded by tools/package_model.py, or derived: 2e-4 x 0.25 at step 6,000 (drop at 5,000)
    assert (chosen.cfg.lr, chosen.cfg.disc_lr) == pytest.approx((5e-5, 5e-5))
    assert chosen.cfg.lr_drop_step == 0  # the config's drop counts a run from scratch's steps
    assert "finetune_lr=auto: lr 5e-05" in chosen.lines[0] and str(source) in chosen.lines[0]


def test_a_checkpoint_without_a_record_derives_its_lr_from_its_config_and_step():
    stored = resolve_config(SHIPPED_RUN)
    before_drop = plan([], metadata(stored, 5000))  # step 5,000's last step (4,999) ran at the full lr
    after_drop = plan([], metadata(stored, 5001))
    assert (before_drop.cfg.lr, after_drop.cfg.lr) == pytest.approx((2e-4, 5e-5))
    assert "derived from its config: lr 0.0002 x 0.25 from step 5000" in after_drop.lines[0]


def test_a_runs_checkpoint_fine_tunes_at_its_recorded_lr():
    stored = resolve_config(SHIPPED_RUN)
    chosen = plan([], metadata(stored, 6000, lr="3e-05", disc_lr="1e-05"))
    assert (chosen.cfg.lr, chosen.cfg.disc_lr) == (3e-5, 1e-5)
    assert "(recorded in it)" in chosen.lines[0]


@pytest.mark.parametrize("peer, drop_step, factor", [
    ("SC-SfMLearner", 0, None), ("SC-Depth v2", 0, None), ("monodepth2", 750, 0.1),
])
def test_a_converted_peer_fine_tunes_at_its_published_lr(peer, drop_step, factor):
    from mgdepth.peers.convert import peer_config

    meta = metadata(peer_config(), 0, origin=json.dumps({"peer": peer}), lr="0.5")  # origin wins
    chosen = plan([], meta, total=1000)
    assert chosen.cfg.lr == 1e-4 and chosen.cfg.lr_drop_step == drop_step
    if factor is not None:  # monodepth2: x 0.1 at epoch 15 of 20, i.e. from 3/4 of the fine-tune on
        assert chosen.cfg.lr_drop_factor == factor
        assert learning_rates(chosen.cfg, 749)[0] == 1e-4 and learning_rates(chosen.cfg, 750)[0] == 1e-5
    assert f"{peer}'s published fine-tuning lr" in chosen.lines[0]


def test_a_given_lr_wins_and_config_keeps_the_configs_schedule():
    meta = metadata(resolve_config(SHIPPED_RUN), 6000, lr="3e-05", origin=json.dumps({"peer": "monodepth2"}))
    given = plan(["finetune_lr=2e-5"], meta)
    assert (given.cfg.lr, given.cfg.disc_lr, given.cfg.lr_drop_step) == (2e-5, 2e-5, 0)
    assert given.lines[0] == "finetune_lr=2e-5: lr 2e-05 (given), constant"
    kept = plan(["finetune_lr=config", "lr=1e-3"], meta)
    assert (kept.cfg.lr, kept.cfg.lr_drop_step, kept.cfg.lr_drop_factor) == (1e-3, 5000, 0.25)
    for bad in ("fast", "0", "-1e-4", "inf"):
        with pytest.raises(MgdepthError, match="'finetune_lr'.*choose auto, config or a learning rate"):
            resolve_config("shipped", [f"finetune_lr={bad}"])


def test_the_warm_up_applies_to_a_fine_tune_and_can_be_turned_off():
    meta = metadata(resolve_config(SHIPPED_RUN), 6000)
    warm = plan(["lr_warmup_steps=7"], meta)  # a fine-tune's warm-up is finetune_warmup_steps (100)
    assert warm.cfg.lr_warmup_steps == 100
    assert learning_rates(warm.cfg, 0)[0] == pytest.approx(5e-5 / 100)
    assert learning_rates(warm.cfg, 49)[0] == pytest.approx(5e-5 / 2)
    assert learning_rates(warm.cfg, 100)[0] == pytest.approx(5e-5)
    assert "finetune_warmup_steps=100" in warm.lines[1] and "moments start at zero" in warm.lines[1]
    cold = plan(["finetune_warmup_steps=0"], meta)
    assert cold.cfg.lr_warmup_steps == 0 and learning_rates(cold.cfg, 0)[0] == pytest.approx(5e-5)


def test_the_optimiser_state_is_loaded_only_when_asked_and_present(tmp_path):
    from mgdepth.checkpoint import STATE_FILE

    meta = metadata(resolve_config(SHIPPED_RUN), 6000)
    weights_only = tmp_path / "packaged"
    weights_only.mkdir()
    with_state = tmp_path / "run_last"
    with_state.mkdir()
    (with_state / STATE_FILE).write_bytes(b"")
    assert plan([], meta, source=with_state).optimizer_state is None  # not asked
    assert "finetune_optimizer_state=true loads it" in plan([], meta, source=with_state).lines[2]
    absent = plan(["finetune_optimizer_state=true"], meta, source=weights_only)
    assert absent.optimizer_state is None and "keeps weights only" in absent.lines[2]
    assert plan(["finetune_optimizer_state=true"], meta, source=with_state).optimizer_state == with_state


def trained_start(folder: Path, cfg, lr: float, steps: int) -> Path:
    """A run's checkpoint without running one: fresh networks, Adam after ``steps`` (zero-gradient)
    steps, and ``lr`` recorded as its last step's."""
    from mgdepth.checkpoint import LearningRates, Progress, save_checkpoint
    from mgdepth.networks import build_networks
    from mgdepth.train.step import make_optimizers

    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    for p in nets.generator_parameters():
        p.grad = torch.zeros_like(p)
    for _ in range(steps):
        opts.gen.step()
    state = {"optimizers": {"gen": opts.gen.state_dict()}, "schedulers": {}, "scaler": None}
    return save_checkpoint(folder, nets, cfg, Progress(step=steps), state, rates=LearningRates(lr))


def test_a_fine_tune_records_its_lr_warms_up_and_continues_adams_state(tmp_path, capsys):
    """End to end on the tiny world: the fine-tune runs at the start's recorded lr after its warm-up,
    with the start's Adam step counts continued, and records the lr of its own last step."""
    from mgdepth.checkpoint import load_training_state, read_weights
    from mgdepth.data.prepared import SnippetDataset
    from mgdepth.train.finetune import load_optimizer_state
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config("basic", epochs=1, epoch_size=2, num_scales=1, max_steps=2, val_batches=0,
                      finetune_warmup_steps=2, finetune_optimizer_state=True)
    start = trained_start(tmp_path / "start", cfg, 3e-5, steps=5)
    train = SnippetDataset(data, "train", cfg.height, cfg.width, cfg.sequence_length, cfg.augment, cfg.seed)
    tuned = run_training(cfg, tmp_path / "tuned", train, init_from=start, progress_bar=False)
    log = capsys.readouterr().err
    assert "lr 3e-05" in log and "(recorded in it)" in log and "Adam's moments and step counts from" in log
    lines = [json.loads(x) for x in (tmp_path / "tuned" / "metrics.jsonl").read_text().splitlines()]
    assert [x["lr"] for x in lines if x["split"] == "train"] == pytest.approx([1.5e-5, 3e-5])
    assert float(read_weights(tuned.last)[1]["lr"]) == pytest.approx(3e-5)
    adam = load_training_state(tuned.last)["optimizers"]["gen"]["state"]
    assert {float(s["step"]) for s in adam.values()} == {7.0}  # 5 steps of the start + 2 of the fine-tune
    with pytest.raises(MgdepthError, match="belongs to all of its networks"):  # --init-modules depth
        load_optimizer_state(None, cfg, start, ["depth"], ["depth", "pose"])


def _running_statistics(nets, name: str) -> list[torch.Tensor]:
    buffers = getattr(nets, name).named_buffers()
    return [b.clone() for n, b in buffers if n.endswith(("running_mean", "running_var"))]


@pytest.mark.parametrize("mode", ["keep", "update"])
def test_kept_batchnorm_statistics_stay_the_checkpoints_through_a_fine_tune_and_its_resume(tmp_path, mode):
    """finetune_batchnorm=keep holds the loaded networks' running statistics through the steps and
    through a resume (the kept list travels in the training state); update lets them follow."""
    import dataclasses

    from mgdepth.checkpoint import load_weights
    from mgdepth.data.prepared import SnippetDataset
    from mgdepth.networks import build_networks
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config("basic", epochs=1, epoch_size=2, num_scales=1, max_steps=1, val_batches=0,
                      finetune_warmup_steps=0, finetune_batchnorm=mode)
    start = trained_start(tmp_path / "start", cfg, 3e-5, steps=1)
    train = SnippetDataset(data, "train", cfg.height, cfg.width, cfg.sequence_length, cfg.augment, cfg.seed)
    run_training(cfg, tmp_path / "tuned", train, init_from=start, progress_bar=False)
    resumed = run_training(dataclasses.replace(cfg, max_steps=2), tmp_path / "tuned", train, resume=True,
                           progress_bar=False)
    assert resumed.progress.step == 2
    before, after = build_networks(cfg), build_networks(cfg)
    load_weights(before, start)
    load_weights(after, resumed.last)
    same = [torch.equal(a, b) for a, b in zip(_running_statistics(before, "depth"),
                                                _running_statistics(after, "depth"), strict=True)]
    assert len(same) == 40 and (all(same) if mode == "keep" else not any(same))  # ResNet-18's 20 layers


def test_step_gated_switches_count_on_from_the_checkpoints_step():
    stored = resolve_config(SHIPPED_RUN)  # the auto-mask joins at step 1,000 of a run from scratch
    shipped = plan(["gan_warmup_steps=6500"], metadata(stored, 6000))
    assert (shipped.cfg.auto_mask_from_step, shipped.cfg.gan_warmup_steps) == (0, 500)
    assert "auto_mask_from_step 1000 -> 0, gan_warmup_steps 6500 -> 500" in shipped.lines[3]
    early = plan([], metadata(stored, 0))  # a model at step 0 (a converted peer) starts its schedule
    assert early.cfg.auto_mask_from_step == 1000 and len(early.lines) == 4


def test_the_demo_fine_tunes_the_shipped_model_at_its_own_lr(tmp_path):
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.checkpoint import read_weights
    from mgdepth.demo import FINETUNE_LR, DemoOptions, demo_config, starting_point

    opts = DemoOptions(out=tmp_path / "demo")
    source, base = starting_point(opts)
    chosen = plan_finetune(demo_config(base, opts), source, read_weights(source)[1], 10**7)
    assert source == shipped_checkpoint() and FINETUNE_LR == "1e-5"  # docs/experiments/demo_finetune.md
    assert (chosen.cfg.lr, chosen.cfg.lr_warmup_steps, chosen.cfg.auto_mask_from_step) == (1e-5, 100, 0)
    assert chosen.cfg.finetune_batchnorm == "keep" and "finetune_batchnorm=keep" in chosen.lines[-1]


def test_freeze_pose_fine_tunes_the_depthnet_on_the_checkpoints_posenet(tmp_path, capsys):
    """freeze_pose=true: the run's PoseNet/MaskNet (weights and BatchNorm statistics) are the start's to
    the bit, its DepthNet moves, the log says so; without a PoseNet to keep, the run is refused."""
    from mgdepth.checkpoint import read_weights
    from mgdepth.data.prepared import SnippetDataset
    from mgdepth.train.loop import run_training

    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config("basic", epochs=1, epoch_size=2, num_scales=1, max_steps=2, val_batches=0,
                      finetune_warmup_steps=0, freeze_pose=True, pose_encoder="resnet18")  # with BatchNorm
    start = trained_start(tmp_path / "start", cfg, 3e-5, steps=1)
    train = SnippetDataset(data, "train", cfg.height, cfg.width, cfg.sequence_length, cfg.augment, cfg.seed)
    tuned = run_training(cfg, tmp_path / "tuned", train, init_from=start, progress_bar=False)
    assert "freeze_pose=true: the PoseNet and its MaskNet keep" in capsys.readouterr().err
    before, after = read_weights(start)[0], read_weights(tuned.last)[0]
    pose = [k for k in before if k.startswith("pose.")]
    assert any(k.endswith("running_mean") for k in pose)
    assert all(torch.equal(before[k], after[k]) for k in pose)
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("depth."))
    with pytest.raises(MgdepthError, match="freeze_pose=true keeps the PoseNet as loaded"):
        run_training(cfg, tmp_path / "fresh", train, progress_bar=False)
