"""`mgdepth report` and the baselines: a self-contained HTML file of any run folder, metrics.json beside
it, and baselines evaluated under the model's own protocol."""

from __future__ import annotations

import base64
import io
import json
import math
import re

import numpy as np
import pytest

from mgdepth import cli
from mgdepth.errors import MgdepthError
from mgdepth.evaluation import baselines
from mgdepth.evaluation.odometry import evaluate_trajectory
from mgdepth.report import read_training_log, report_paths, run_data

SECTIONS = ("metrics", "depth", "masks", "trajectory", "training", "details")


@pytest.fixture(scope="module")
def report_run(module_tmp):
    """A run folder holding an untrained 32x96 checkpoint and a short training log, plus held-out data."""
    from mgdepth.checkpoint import Progress, save_checkpoint
    from mgdepth.config import resolve_config
    from mgdepth.networks import build_networks
    from mgdepth.report import held_out_data

    root = module_tmp.mktemp("report")
    cfg = resolve_config("cpu-small", ["height=32", "width=96"])
    run = root / "run"
    save_checkpoint(run / "checkpoints" / "last", build_networks(cfg), cfg, Progress(step=20))
    lines = [
        {"split": "train", "step": s, "epoch": 0, "losses": {"total": 0.2 - s / 200, "rec": 0.1, "gan": 0.7,
                                                             "disc": 1.3}}
        for s in (5, 10, 15, 20)
    ]  # fmt: skip
    lines.append({"split": "train", "event": "skipped_step", "step": 12, "losses": {"total": "nan"}})
    lines.append({"split": "val", "step": 20, "epoch": 0, "metrics": {"photometric": 0.15, "abs_rel": 0.3}})
    text = "".join(json.dumps(r) + "\n" for r in lines) + '{"half a line'
    (run / "metrics.jsonl").write_text(text, encoding="utf-8")
    data = held_out_data(root / "data", 32, 96, scenes=(1, 0, 1), frames=6, test_frames=20)
    return run, data.root


def _images(page: str) -> list[str]:
    return re.findall(r'<img[^>]* src="([^"]+)"', page)


def test_report_command_writes_self_contained_html_and_metrics(report_run, tmp_path):
    from PIL import Image

    run, data = report_run
    out = tmp_path / "r.html"
    assert cli.main(["report", str(run), "--data", str(data), "--out", str(out), "--no-progress"]) == 0
    page = out.read_text(encoding="utf-8")
    for section in SECTIONS:
        assert f'<section id="{section}">' in page
    assert "<style>" in page and "<link" not in page and "<script src" not in page
    assert not re.search(r'(src|href)="(https?:)?//', page)
    sources = _images(page)
    # depth grid, two mask grids, the MaskNet-vs-true-geometry panel, trajectory, loss curves
    assert len(sources) == 3 * 4 + 2 * 8 + 2 + 2
    assert "Depth per class" in page and "What MaskNet masks" in page
    assert "out-of-view border zeroed in both" in page  # the discriminator-shortcut rows
    assert "AUC (real above fake)" in page
    summary = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    by_class = summary["depth"]["by_class"]
    assert set(by_class["model"]) >= {"ground", "objects"} and "layout" in by_class
    assert "Depth per true distance" in page
    by_distance = summary["depth"]["by_distance"]
    assert "layout" in by_distance and all(m["median_ratio"] > 0 for m in by_distance["model"].values())
    contrast = summary["depth"]["object_contrast"]
    assert "protocol" in contrast and all(0.0 <= m["visible"] <= 1.0 for m in contrast["model"].values())
    assert "Objects as objects" in page
    coverage = summary["masknet"]["coverage"]
    assert set(coverage) == {"out_of_view", "occluded", "moving", "visible_static"}
    assert 0.0 <= coverage["visible_static"]["kept"] <= 1.0
    for uri in sources:
        prefix = "data:image/png;base64,"
        assert uri.startswith(prefix)
        with Image.open(io.BytesIO(base64.b64decode(uri[len(prefix) :]))) as img:
            assert img.format == "PNG" and img.width > 0 and img.height > 0
    assert "up to step 20" in page  # the loss curves read the log (bad lines and events skipped)

    metrics = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    assert metrics["step"] == 20 and metrics["depth"]["n_images"] == 20
    for name in ("model", "constant", "layout"):
        assert all(math.isfinite(v) for v in metrics["depth"][name].values())
    assert math.isfinite(metrics["trajectory"]["model"]["ate"])
    assert math.isfinite(metrics["trajectory"]["refined"]["ate"])  # the refined row, by default
    assert metrics["trajectory"]["refine_steps"] == 30
    breakdown = metrics["trajectory"]["breakdown"]
    assert set(breakdown) == {"protocol", "model", "refined"}
    assert math.isfinite(breakdown["model"]["rotation_scale"]) and "Where the drift comes from" in page
    # A 20-frame drive is shorter than KITTI's 100 m segments: drift is undefined and the report says so.
    assert metrics["trajectory"]["model"]["t_err"] is None
    assert any("100 m" in note for note in metrics["notes"])
    embedded = re.search(r'<script type="application/json" id="metrics-data">(.*?)</script>', page, re.S)
    assert json.loads(embedded.group(1))["depth"]["model"] == metrics["depth"]["model"]


def test_report_uses_the_runs_own_data(report_run, tmp_path):
    run, data = report_run
    assert run_data(run) is None  # no run.json yet
    (run / "run.json").write_text(json.dumps({"data": str(data), "world": False}), encoding="utf-8")
    try:
        found = run_data(run)
        assert found is not None and found.test_scenes == ["heldout_test_000"]
        assert found.train_scenes == ["heldout_train_000"]
    finally:
        (run / "run.json").unlink()


def test_report_errors_name_the_fix(report_run, tmp_path):
    run, _ = report_run
    with pytest.raises(MgdepthError, match=r"must end in \.html"):
        report_paths(run, tmp_path / "r.txt")
    assert report_paths(run, None) == (run / "report.html", run / "metrics.json")
    assert cli.main(["report", str(tmp_path / "missing")]) == 2
    assert cli.main(["report", str(run), "--data", str(tmp_path)]) == 2  # no test scenes there


def test_training_log_reader_skips_events_and_broken_lines(report_run):
    train, val = read_training_log(report_run[0])
    assert [r["step"] for r in train] == [5, 10, 15, 20]
    assert [r["step"] for r in val] == [20]


# --------------------------------------------------------------------------- baselines


def test_layout_prior_is_the_per_pixel_median_of_valid_depth():
    maps = np.array(
        [
            [[1.0, 0.0], [10.0, 0.0]],
            [[3.0, 0.0], [20.0, 0.0]],
            [[2.0, 0.0], [0.0, 90.0]],  # 0 and > 80 m are invalid, as in the protocol
        ]
    )
    prior = baselines.layout_prior(maps)
    assert prior[0, 0] == 2.0  # median of 1, 2, 3
    assert prior[1, 0] == 15.0  # median of the two valid values
    assert prior[0, 1] == prior[1, 1] == np.median([1, 3, 2, 10, 20])  # never valid: the global median
    with pytest.raises(MgdepthError):
        baselines.layout_prior([])


def test_depth_baselines_share_the_protocol():
    rng = np.random.default_rng(0)
    layout = rng.uniform(2, 60, (8, 12)).astype(np.float32)
    gts = [layout * s for s in (1.0, 2.0)]  # the same layout at two scales
    results = baselines.evaluate_depth_baselines(gts, layout)
    assert results["layout"]["abs_rel"] == pytest.approx(0.0, abs=1e-9)  # median scaling absorbs the scale
    assert results["layout"]["a1"] == 1.0
    assert results["constant"]["abs_rel"] > 0.2
    assert "layout" not in baselines.evaluate_depth_baselines(gts, None)


def test_straight_line_baseline():
    line = baselines.straight_line_trajectory(50, step=0.5)
    assert line.shape == (50, 4, 4)
    assert np.allclose(line[:, :3, :3], np.eye(3)) and np.allclose(np.diff(line[:, 2, 3]), 0.5)
    # Any straight drive is matched exactly after Sim(3) alignment; a curved one is not.
    gt = baselines.straight_line_trajectory(50, step=1.3)
    gt[:, 0, 3] = 0.7 * gt[:, 2, 3]
    assert evaluate_trajectory(gt, line, align_mode="7dof")["ate"] < 1e-9
    curve = gt.copy()
    curve[:, 0, 3] = 0.02 * gt[:, 2, 3] ** 2
    assert evaluate_trajectory(curve, line, align_mode="7dof")["ate"] > 1.0
    with pytest.raises(MgdepthError):
        baselines.straight_line_trajectory(1)


def test_running_mean_of_the_loss_curves_skips_nan():
    from mgdepth.report.figures import _running_mean

    out = _running_mean([1.0, 2.0, 3.0, float("nan"), 5.0], 2)
    assert np.allclose(out, [1.0, 1.5, 2.5, 3.0, 5.0])


def test_report_refine_steps_zero_leaves_only_posenet_and_negative_is_refused(report_run, tmp_path):
    run, data = report_run
    out = tmp_path / "plain.html"
    argv = ["report", str(run), "--data", str(data), "--out", str(out), "--no-progress"]
    assert cli.main([*argv, "--refine-steps", "0"]) == 0
    trajectory = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))["trajectory"]
    assert "refined" not in trajectory and trajectory["refine_steps"] == 0
    assert "refinement (" not in out.read_text(encoding="utf-8")
    assert cli.main([*argv, "--refine-steps", "-1"]) == 2


def _prepared_without(root, what: str):
    """A prepared folder whose test scene lacks depth (KITTI odometry) or poses (KITTI raw)."""
    from mgdepth.data.prepared_format import Frame, write_scene, write_split_files

    K = np.array([[40.0, 0, 48], [0, 40.0, 16], [0, 0, 1]])
    frames = []
    for i in range(6):
        pose = np.eye(4)
        pose[2, 3] = i
        frames.append(Frame(np.full((32, 96, 3), 20 * i, np.uint8),
                            depth=None if what == "depth" else np.full((32, 96), 5.0, np.float32),
                            pose=None if what == "poses" else pose))  # fmt: skip
    write_scene(root, "09", iter(frames), K)
    write_split_files(root, {"train": [], "test": ["09"]})
    return root


def test_report_says_when_the_runs_data_cannot_be_scored(report_run, tmp_path, capsys, monkeypatch):
    import mgdepth.report.protocol
    from mgdepth.report import eval_data_in, run_data_problem

    run, data = report_run
    # The held-out world the report falls back to: the fixture's, already rendered (saves 30 s).
    monkeypatch.setattr(mgdepth.report.protocol, "held_out_data", lambda *a, **k: eval_data_in(data, "world"))
    assert run_data_problem(run) is None  # no run.json: nothing to explain
    odom = _prepared_without(tmp_path / "odom", "depth")
    raw = _prepared_without(tmp_path / "raw", "poses")
    try:
        (run / "run.json").write_text(json.dumps({"data": str(odom)}), encoding="utf-8")
        assert "has no depth/*.npy in its test scenes" in run_data_problem(run)
        (run / "run.json").write_text(json.dumps({"data": str(raw)}), encoding="utf-8")
        assert "has no poses.txt in its test scenes" in run_data_problem(run)
        out = tmp_path / "r.html"
        assert cli.main(["report", str(run), "--out", str(out), "--refine-steps", "0"]) == 0
        captured = capsys.readouterr()
        assert "evaluating on a rendered held-out world instead" in captured.err
        assert "not the run's own data" in captured.out
        notes = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))["notes"]
        assert "has no poses.txt" in notes[0] and "rendered held-out world instead" in notes[0]
    finally:
        (run / "run.json").unlink()


def test_report_on_the_built_in_world_scores_the_metric_trajectory_unaligned(tmp_path):
    """On the built-in world (camera 1.65 m above the road, mounted level) the report adds PoseNet's
    trajectory in metres from the camera height, scored with no alignment, beside the other rows."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.evaluation.odometry import evaluate_trajectory
    from mgdepth.report import evaluate, held_out_data, render_html

    data = held_out_data(tmp_path / "data", 64, 224, scenes=(1, 0, 1), frames=6, test_frames=24)
    model = load_model(shipped_checkpoint(), device="cpu")
    ev = evaluate(model, data, refine_steps=0)
    metric = ev.trajectory["metric"]
    assert metric["camera_height"] == 1.65 and metric["depth_scale"] > 0
    assert metric["length_factor"] is not None and 0.7 < metric["length_factor"] < 1.5
    # Recomputed through the API and the odometry metrics: the row is the unaligned metric trajectory.
    from mgdepth.data.prepared import load_scene
    from mgdepth.evaluation.odometry import anchor
    from mgdepth.io import read_image

    scene = load_scene(data.root / data.test_scenes[0], data.test_scenes[0])
    api = model.predict_metric_trajectory([read_image(f) for f in scene.frames], scene.intrinsics, 1.65,
                                          camera_pitch_deg=0.0)
    gt = anchor(np.asarray(scene.poses, dtype=np.float64))
    assert metric["ate"] == pytest.approx(evaluate_trajectory(gt, api.poses, align_mode="none")["ate"])
    assert metric["ate"] != pytest.approx(ev.trajectory["model"]["ate"])
    page = render_html(ev, tmp_path / "run")
    assert "in metres from the camera height (1.65 m), no alignment" in page
    assert "searched against the road" in page
    assert "metric" in ev.summary()["trajectory"]
