import json

import pytest

from mgdepth.cli import main


@pytest.mark.slow
def test_ablate_trains_each_preset_and_prints_a_table1_table(tmp_path, capsys):
    out = tmp_path / "abl"
    argv = [
        "ablate",
        "--out",
        str(out),
        "--presets",
        "basic",
        "bmp",
        "--steps",
        "2",
        "--world-frames",
        "8",
        "depth_encoder=resnet18",
        "height=32",
        "width=96",
        "epoch_size=2",
        "val_batches=1",
        "num_workers=0",
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    text = captured.out
    assert "| L_basic | 96x32 |" in text and "L^Mb_GAN" in text
    assert "ablate [1/2] basic: training 2 steps" in captured.err  # progress, preset by preset
    assert "ablate [2/2] bmp: abs rel" in captured.err
    rows = json.loads((out / "ablation.json").read_text())["rows"]
    assert [r["preset"] for r in rows] == ["basic", "bmp"]
    for r in rows:
        assert r["steps"] == 2 and r["metrics"]["n_images"] > 0
        assert 0 < r["metrics"]["abs_rel"] < 10 and 0 <= r["metrics"]["a1"] <= 1
    # A rerun with the same budget reuses the results instead of training again.
    stamp = (out / "basic" / "ablation_result.json").stat().st_mtime_ns
    assert main([*argv, "--no-progress"]) == 0
    assert (out / "basic" / "ablation_result.json").stat().st_mtime_ns == stamp
    assert "ablate [" not in capsys.readouterr().err
    assert main(["ablate", "--out", str(out), "--presets", "bpm"]) == 2
