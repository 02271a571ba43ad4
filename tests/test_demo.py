"""`mgdepth demo`: the whole pipeline end to end at a tiny size, the time budget, the held-out seeds and
the shipped model against the constant-depth baseline."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from mgdepth import cli
from mgdepth.data.world import SEEDS_PER_BASE, SPLIT_SEED_OFFSET, held_out_seed, render_sequence, scene_seed
from mgdepth.demo import DemoOptions, StageBar, evaluation_reserve, run_demo
from mgdepth.errors import MgdepthError
from mgdepth.report import DEPTH_FRAMES

SECTIONS = ("metrics", "depth", "masks", "trajectory", "training", "details")
# 32x96 keeps every stage to seconds; 130 test frames drive ~131 m, enough for KITTI's 100 m segments.
# Three refinement steps exercise the refined-trajectory row without the default's 30.
TINY = dict(height=32, width=96, scenes=(1, 1, 1), frames=6, test_frames=130, refine_steps=3, progress=False)


@pytest.fixture(scope="module")
def demo_run(module_tmp):
    out = module_tmp.mktemp("demo") / "run"
    # A budget of 0.6 s is spent before training starts, so the deadline stops it after its first step.
    result = run_demo(DemoOptions(out=out, minutes=0.01, from_scratch=True, **TINY))
    return result


def _finite_numbers(tree) -> list[float]:
    if isinstance(tree, dict):
        return [x for v in tree.values() for x in _finite_numbers(v)]
    if isinstance(tree, float | int) and not isinstance(tree, bool):
        return [float(tree)]
    return []


def test_demo_writes_a_run_folder_and_a_report(demo_run):
    run = demo_run.run_dir
    for name in ("config.yaml", "command.txt", "run.json", "demo.json", "metrics.jsonl", "report.html"):
        assert (run / name).is_file(), name
    assert (run / "checkpoints" / "last" / "manifest.json").is_file()
    # best and last only: with keep_every a deadline-bound run warned of 20,000 kept copies at its start
    assert re.search(r"^keep_every: 0$", (run / "config.yaml").read_text(), re.M)
    assert any((run / "tensorboard").iterdir())
    page = demo_run.report.read_text(encoding="utf-8")
    for section in SECTIONS:
        assert f'<section id="{section}">' in page, section
    # Self-contained: every picture inline, nothing fetched from elsewhere.
    sources = re.findall(r'<img[^>]* src="([^"]+)"', page)
    assert len(sources) >= 3 * 4 + 2 * 8 + 1  # depth grid, two mask grids, trajectory
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r'(src|href)="(https?:)?//', page)


def test_demo_metrics_are_finite_and_beside_baselines(demo_run):
    metrics = json.loads(demo_run.metrics.read_text(encoding="utf-8"))
    depth = metrics["depth"]
    for name in ("model", "constant", "layout"):
        assert set(depth[name]) == {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}
        assert all(math.isfinite(v) for v in depth[name].values())
    assert depth["n_images"] == min(DEPTH_FRAMES, 130)  # evenly spaced over the test drive
    traj = metrics["trajectory"]
    assert traj["n_frames"] == 130 and traj["path_length_m"] > 100
    for name in ("model", "refined", "straight"):
        for key in ("t_err", "r_err", "ate"):
            assert isinstance(traj[name][key], float) and math.isfinite(traj[name][key]), (name, key)
    assert traj["refine_steps"] == 3 and traj["refined"] != traj["model"]
    assert "PoseNet + refinement (3 steps)" in demo_run.report.read_text(encoding="utf-8")
    assert all(math.isfinite(x) for x in _finite_numbers(metrics))
    assert metrics["demo"]["training"]["stop_reason"] == "deadline"
    assert metrics["demo"]["training"]["steps"] == 1


def test_demo_budget_stops_training_at_the_deadline(demo_run):
    assert demo_run.training["steps"] == 1
    assert demo_run.training["stop_reason"] == "deadline"
    # Stopped inside an epoch, the last steps are validated too, so that 'best' can be the final model.
    lines = (demo_run.run_dir / "metrics.jsonl").read_text().splitlines()
    assert [r["step"] for r in map(json.loads, lines) if r.get("split") == "val"] == [1]
    assert (demo_run.run_dir / "checkpoints" / "best").is_dir()
    assert {"render held-out world", "train from scratch", "evaluate depth"} <= set(demo_run.timings)


def test_demo_minutes_zero_evaluates_the_given_checkpoint(demo_run, tmp_path):
    out = tmp_path / "zero"
    code = cli.main(
        ["demo", "--out", str(out), "--minutes", "0", "--checkpoint", str(demo_run.run_dir), "--no-progress",
         "--height", "32", "--width", "96", "--world-scenes", "1,0,1", "--world-frames", "6",
         "--test-frames", "12"]
    )  # fmt: skip
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["demo"]["training"]["steps"] == 0
    assert metrics["step"] == 1  # the checkpoint trained by the fixture's run, copied into this one
    assert (out / "checkpoints" / "last" / "model.safetensors").is_file()
    assert not (out / "metrics.jsonl").exists()


def test_demo_refuses_an_existing_run_and_bad_options(demo_run, tmp_path):
    with pytest.raises(MgdepthError, match="already holds a run"):
        run_demo(DemoOptions(out=demo_run.run_dir, minutes=0.01, from_scratch=True, **TINY))
    with pytest.raises(MgdepthError, match="untrained"):
        run_demo(DemoOptions(out=tmp_path / "x", minutes=0, from_scratch=True, **TINY))
    with pytest.raises(MgdepthError, match="--height and --width"):
        run_demo(DemoOptions(out=tmp_path / "y", height=32, progress=False))
    assert cli.main(["demo", "--out", str(tmp_path / "z"), "--world-scenes", "0,1,1"]) == 2


def test_evaluation_reserve_follows_the_render_time_within_bounds():
    assert evaluation_reserve(600, 30) == 60  # 2 x the render time
    assert evaluation_reserve(600, 2) == 30  # at least 30 s
    assert evaluation_reserve(600, 300) == 150  # at most a quarter of the budget
    assert evaluation_reserve(8, 30) == 2


def test_stage_bar_in_a_log_prints_one_line_a_stage_with_the_time_left(capsys):
    bar = StageBar(budget_s=60.0, enabled=True)  # captured stderr is no terminal: lines, not a bar
    bar.stage("render", lambda: "3/4 frames")
    bar.stage("fine-tune")
    timings = bar.close()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[0].endswith("s left] render") and lines[1].endswith("] fine-tune")
    assert "60 s left" in lines[0] or "59 s left" in lines[0]
    assert list(timings) == ["render", "fine-tune"] and all(v >= 0 for v in timings.values())
    quiet = StageBar(budget_s=None, enabled=False)
    quiet.stage("x")
    assert "x" in quiet.close() and capsys.readouterr().err == ""


def test_held_out_seeds_are_disjoint_from_the_training_world():
    for train_seed in (0, 1, 7, 9000):
        base = held_out_seed(train_seed)
        assert base != train_seed
        trained = {scene_seed(train_seed, split, i) for split in SPLIT_SEED_OFFSET for i in range(20_000)}
        held_out = {scene_seed(base, split, i) for split in SPLIT_SEED_OFFSET for i in range(50)}
        assert not trained & held_out
    assert held_out_seed(0) * SEEDS_PER_BASE > scene_seed(0, "test", 19_999)


def test_shipped_model_beats_constant_depth():
    from mgdepth.assets import shipped_checkpoint

    try:
        checkpoint = shipped_checkpoint()
    except MgdepthError as err:
        pytest.skip(f"the shipped model is missing from this checkout: {err}")
    from mgdepth.api import load_model
    from mgdepth.evaluation.baselines import constant_depth
    from mgdepth.evaluation.depth import aggregate, evaluate_depth_pair

    model = load_model(checkpoint, device="cpu")
    seq = render_sequence(
        scene_seed(held_out_seed(model.config.seed), "test", 0), 40, model.height, model.width
    )
    frames = [seq.render(i) for i in range(0, 40, 8)]
    preds = model.predict_depth([f.image for f in frames])
    ours = aggregate(
        [evaluate_depth_pair(p, f.depth, protocol="generic") for p, f in zip(preds, frames, strict=True)]
    )
    const = aggregate(
        [evaluate_depth_pair(constant_depth(f.depth.shape), f.depth, protocol="generic") for f in frames]
    )
    assert ours["abs_rel"] < 0.8 * const["abs_rel"]
    assert ours["a1"] > const["a1"]
    assert np.isfinite(list(ours.values())).all()


def test_bf16_only_where_the_hardware_has_it():
    import torch

    from mgdepth.perf import fast_bf16

    cpu = torch.device("cpu")
    amx = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f amx_bf16 amx_tile\n"
    avx2 = "processor\t: 0\nflags\t\t: fpu sse avx2 fma\n"
    assert fast_bf16(cpu, amx) and fast_bf16(cpu, amx.replace("amx_bf16", "avx512_bf16"))
    assert not fast_bf16(cpu, avx2) and not fast_bf16(cpu, "")
    assert not fast_bf16(torch.device("meta"))
