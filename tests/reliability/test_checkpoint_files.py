"""Path-level rows of class ``checkpoint`` (docs/reliability.md, "Paths between files and commands"): a
checkpoint brings only its own files, hashed, with a validated config; each row runs through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

import json
import re

from tests.reliability.common import (
    CHECKPOINT_COMMANDS,
    ROWS,
    Row,
    Scenario,
    _argv,
    _checkpoint_with_config,
    _copy_checkpoint,
    _escaping_checkpoint,
    class_test,
    row,
    rows_of,
)


def _register_checkpoint_rows() -> None:
    for command, template in CHECKPOINT_COMMANDS.items():

        def escape(tmp, shared, template=template):
            evil, victim, payload = _escaping_checkpoint(tmp, shared)
            return Scenario(
                _argv(template, tmp, shared, evil),
                mentions=[str(evil), "../../../victim"],
                protected=[victim, payload],
                absent=[tmp / "demo" / "victim", tmp / "exported", tmp / "pred"],
            )

        ROWS.append(
            Row(
                f"ckpt-manifest-escape-{command}",
                command,
                "a checkpoint whose manifest.json names '../../../victim' (size and hash of a payload)",
                "exit 2, names the manifest entry; the victim file outside is untouched",
                escape,
                klass="checkpoint",
                module=__name__,
            )
        )


_register_checkpoint_rows()


@row(
    "predict-depth",
    "a checkpoint whose stored config asks for disc_base_channels=10**9",
    "exit 2 before any network is built, names the key and the limit",
    klass="checkpoint",
)
def row_ckpt_config_huge_width(tmp, shared):
    config = dict(shared["cfg"].to_dict(), disc_base_channels=10**9)
    crafted = _checkpoint_with_config(tmp, shared, json.dumps(config))
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["predict-depth"], tmp, shared, crafted),
        mentions=["disc_base_channels", "256"],
        absent=[tmp / "pred"],
        alarm=60,
    )


@row(
    "export",
    "a checkpoint whose stored config is nested 100000 levels deep",
    "exit 2, 'nested too deeply'; no recursion crash",
    klass="checkpoint",
)
def row_ckpt_config_deep_nesting(tmp, shared):
    crafted = _checkpoint_with_config(tmp, shared, "[" * 100_000 + "]" * 100_000)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["export"], tmp, shared, crafted),
        mentions=[str(crafted), "nested"],
        absent=[tmp / "exported"],
    )


@row("eval-depth", "a manifest whose file size is 1e999", "exit 2, names the manifest", klass="checkpoint")
def row_ckpt_manifest_size_1e999(tmp, shared):
    folder = _copy_checkpoint(shared, tmp / "ckpt")
    path = folder / "manifest.json"
    text = re.sub(r'"bytes": \d+', '"bytes": 1e999', path.read_text(), count=1)
    path.write_text(text)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["eval-depth"], tmp, shared, folder),
        mentions=[str(folder), "1e999"],
        absent=[tmp / "e.json"],
    )


@row(
    "predict-depth",
    "a checkpoint whose manifest lists the weights as a symlink to a file elsewhere",
    "exit 2, 'not a regular file'",
    klass="checkpoint",
)
def row_ckpt_weights_symlink(tmp, shared):
    folder = _copy_checkpoint(shared, tmp / "ckpt")
    real = tmp / "elsewhere.safetensors"
    (folder / "model.safetensors").rename(real)
    (folder / "model.safetensors").symlink_to(real)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["predict-depth"], tmp, shared, folder),
        mentions=[str(folder), "regular file"],
        absent=[tmp / "pred"],
    )


test_checkpoint_brings_only_its_own_files = class_test('checkpoint', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('checkpoint', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
