import json

import pytest

from mgdepth.config import PRESETS, TABLE1_PRESETS, Config, resolve_config
from mgdepth.errors import MgdepthError


def test_defaults_are_the_papers():
    c = Config()
    assert (c.alpha1, c.alpha2, c.alpha3, c.alpha4) == (1.0, 0.5, 0.85, 0.2)
    assert (c.phi, c.beta, c.gamma, c.theta) == (0.5, 0.3, 1e-4, 0.9)
    assert (c.lr, c.adam_beta1, c.adam_beta2, c.epochs) == (2e-4, 0.9, 0.999, 50)
    assert c.mask_processing == "boolean" and c.use_mask and c.use_gan and c.use_scale


def test_every_table1_row_has_a_preset_with_the_right_switches():
    assert TABLE1_PRESETS == [
        "basic",
        "basic+scale",
        "basic+scale+gan",
        "masked+scale+gan+mask",
        "fmp",
        "bmp",
        "masknet-noskip",
    ]
    rows = {name: resolve_config(name) for name in PRESETS}
    assert not rows["basic"].use_scale and not rows["basic"].use_gan and not rows["basic"].use_mask
    assert rows["basic+scale+gan"].use_gan and rows["basic+scale+gan"].mask_processing == "none"
    assert rows["masked+scale+gan+mask"].use_mask and rows["masked+scale+gan+mask"].mask_processing == "none"
    assert rows["fmp"].mask_processing == "float" and rows["bmp"].mask_processing == "boolean"
    assert not rows["masknet-noskip"].mask_skips
    assert rows["gamma-1e-2"].gamma == 0.01 and rows["beta-0.25"].beta == 0.25
    assert (rows["640x192"].height, rows["640x192"].width) == (192, 640)


def test_overrides_are_typed_and_unknown_keys_are_named():
    c = resolve_config("bmp", ["batch_size=8", "use_gan=false", "lr=1e-3"])
    assert c.batch_size == 8 and c.use_gan is False and c.lr == 1e-3
    with pytest.raises(MgdepthError, match="batch_sise.*batch_size"):
        resolve_config("bmp", ["batch_sise=8"])
    with pytest.raises(MgdepthError, match="height"):
        resolve_config("bmp", ["height=130"])
    with pytest.raises(MgdepthError, match="theta"):
        resolve_config("bmp", ["theta=1.5"])
    with pytest.raises(MgdepthError, match="lr"):
        resolve_config("bmp", ["lr=nan"])
    with pytest.raises(MgdepthError, match="key=value"):
        resolve_config("bmp", ["lr"])
    with pytest.raises(MgdepthError, match="unknown preset"):
        resolve_config("bpm")


def test_config_files_with_a_base_preset(tmp_path):
    f = tmp_path / "run.yaml"
    f.write_text("preset: fmp\nbatch_size: 2\ngamma: 0.001\n")
    c = resolve_config(str(f))
    assert c.mask_processing == "float" and c.batch_size == 2 and c.gamma == 0.001
    j = tmp_path / "run.json"
    j.write_text(json.dumps({"epochs": 3, "nonsense": 1}))
    with pytest.raises(MgdepthError, match="nonsense"):
        resolve_config(str(j))
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just\n- a list\n")
    with pytest.raises(MgdepthError, match="mapping"):
        resolve_config(str(bad))


def test_the_shipped_preset_is_the_config_the_shipped_weights_were_trained_with():
    import dataclasses

    from mgdepth.assets import shipped_checkpoint
    from mgdepth.checkpoint import load_networks

    try:
        checkpoint = shipped_checkpoint()
    except MgdepthError as err:
        pytest.skip(f"the shipped model is missing from this checkout: {err}")
    _, trained = load_networks(checkpoint)
    preset = resolve_config("shipped")
    # How its run was stopped, not what it learnt: epochs=44 with max_steps=6000 ends where 24 epochs of
    # 250 steps end.
    stopping = {"epochs", "max_steps"}
    differ = {
        f.name: (getattr(trained, f.name), getattr(preset, f.name))
        for f in dataclasses.fields(Config)
        if getattr(trained, f.name) != getattr(preset, f.name)
    }
    assert set(differ) <= stopping, differ
    assert trained.max_steps == preset.epochs * preset.epoch_size == 6000
    assert trained.lr_drop_step == preset.lr_drop_step == 5000


# --------------------------------------------------------------------------- retired switches and variants


@pytest.mark.parametrize("name", sorted(__import__("mgdepth.config").config.RETIRED))
def test_a_retired_switch_loads_at_its_old_default_and_is_refused_otherwise(name, tmp_path):
    import dataclasses

    import yaml

    from mgdepth.config import RETIRED, RETIRED_AT, apply_overrides, load_config_file

    old = RETIRED[name].default
    assert name not in {f.name for f in dataclasses.fields(Config)}
    # a stored config (checkpoint, run folder) holds every key it had, the retired ones at their default
    stored = tmp_path / "config.yaml"
    stored.write_text(yaml.safe_dump({**Config().to_dict(), name: old}))
    assert load_config_file(stored) == Config()
    assert apply_overrides(Config(), {name: str(old).lower()}) == Config()  # as a key=value override
    other = {bool: True, str: "full", int: 3, float: 1.0}[type(old)]
    for source in ({name: other}, [f"{name}={other}"]):
        with pytest.raises(MgdepthError, match=rf"'{name}' = .*retired on 2026-12-23.*{RETIRED_AT}"):
            resolve_config("bmp", source)
    stored.write_text(yaml.safe_dump({**Config().to_dict(), name: other}))
    with pytest.raises(MgdepthError, match=rf"'{name}' = .* in {stored}: .*retired"):
        load_config_file(stored)


def test_an_old_run_folder_resumes_with_its_retired_keys_at_their_defaults(tmp_path):
    import yaml

    from mgdepth.config import RETIRED
    from mgdepth.run_folder import CONFIG_FILE
    from mgdepth.train.session import resume_config

    run = tmp_path / "run"
    run.mkdir()
    old = {**resolve_config("cpu-small").to_dict(), **{k: r.default for k, r in RETIRED.items()}}
    (run / CONFIG_FILE).write_text(yaml.safe_dump(old, sort_keys=False))
    assert resume_config(run, ["max_steps=5"]) == resolve_config("cpu-small", ["max_steps=5"])


def test_the_variant_keys_are_the_switches_tabled_in_docs_training_md():
    import re
    from pathlib import Path

    from mgdepth.config import key_equation, key_variant, variant_keys

    doc = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text(encoding="utf-8")
    table = doc.split("## Switches not in the paper", 1)[1].split("\n## ", 1)[0]
    tabled = {k for row in table.splitlines() if row.startswith("| `") for k in
              re.findall(r"`([a-z0-9_]+)[=`]", row.split("|")[1])}
    assert tabled == set(variant_keys())
    for name in variant_keys():  # each names where it comes from and points to a measurement or says none
        note = key_variant(name)
        assert "docs/" in note or "not measured" in note or "preset" in note, (name, note)
        for path in re.findall(r"docs/[\w/.]+\.md", note):
            assert (Path(__file__).resolve().parents[1] / path).is_file(), (name, path)
    assert key_equation("mask_processing") and "mask_processing" not in variant_keys()


def test_every_config_key_is_exercised_by_some_test():
    """A cheap static check: each key is named as a word in a test file other than this one (an
    override, ``cfg.key``, a dict key), or marked there with ``# exercises: key``."""
    import dataclasses
    import re
    from pathlib import Path

    here = Path(__file__).resolve()
    text = "\n".join(p.read_text(encoding="utf-8") for p in sorted(here.parent.rglob("*.py")) if p != here)
    names = {f.name for f in dataclasses.fields(Config)}
    missing = sorted(n for n in names if not re.search(rf"(?<![\w]){n}(?![\w])", text))
    assert not missing, f"config keys that no test names: {missing}"
