"""Checkpoints: safetensors weights + a weights-only training state, written atomically.

A checkpoint is a folder::

    model.safetensors    every tensor of every network, keys "depth.*", "pose.*", "disc.*";
                         metadata: format, version, config (JSON), architecture, step, epoch,
                         lr and disc_lr (the learning rates of the last step: a fine-tune's start)
    training_state.pt    optimiser/scaler states, RNG states, step, epoch, position in the epoch,
                         best metric, bad-step count; plain containers and tensors only, read with
                         torch.load(weights_only=True)
    manifest.json        written last: file sizes and SHA-256 sums; without it the folder is incomplete

The folder is written under a temporary name in the same parent and renamed into place; the
previous folder of that name is moved aside first and deleted after. A kill at any moment leaves
either the old or the new folder complete, and :func:`recover_checkpoints` (run before training)
puts the newest complete one back under its name. A run folder holds ``last``, ``best`` and, with
``keep_every=N``, a kept copy ``step_NNNNNNN`` every N steps (:func:`kept_checkpoints`).
Nothing here unpickles arbitrary objects.
"""

from mgdepth.checkpoint.files import (
    BEST,
    FORMAT,
    FORMAT_VERSION,
    KEPT_PREFIX,
    LAST,
    MANIFEST_FILE,
    MODULE_NAMES,
    STATE_FILE,
    WEIGHTS_FILE,
    _newest_complete,
    file_sha256,
    kept_checkpoints,
    kept_name,
    manifest_problem,
    read_manifest,
    recover_checkpoints,
    resolve_checkpoint,
    resume_point,
    verify_files,
)
from mgdepth.checkpoint.load import (
    config_from_metadata,
    ended_learning_rates,
    load_networks,
    load_training_state,
    load_weights,
    progress_from_state,
    read_config,
    read_weights,
    recorded_learning_rates,
)
from mgdepth.checkpoint.save import (
    LearningRates,
    Progress,
    architecture_string,
    capture_rng_state,
    checkpoint_bytes,
    copy_checkpoint,
    disk_room_warning,
    restore_rng_state,
    save_checkpoint,
)
from mgdepth.run_folder import CHECKPOINTS_DIR

__all__ = [
    "BEST",
    "CHECKPOINTS_DIR",
    "FORMAT",
    "FORMAT_VERSION",
    "KEPT_PREFIX",
    "LAST",
    "MANIFEST_FILE",
    "MODULE_NAMES",
    "STATE_FILE",
    "WEIGHTS_FILE",
    "LearningRates",
    "Progress",
    "architecture_string",
    "capture_rng_state",
    "checkpoint_bytes",
    "config_from_metadata",
    "ended_learning_rates",
    "copy_checkpoint",
    "disk_room_warning",
    "kept_checkpoints",
    "kept_name",
    "load_networks",
    "load_training_state",
    "load_weights",
    "manifest_problem",
    "progress_from_state",
    "read_config",
    "read_manifest",
    "read_weights",
    "recorded_learning_rates",
    "recover_checkpoints",
    "resolve_checkpoint",
    "restore_rng_state",
    "resume_point",
    "save_checkpoint",
    "verify_files",
    "_newest_complete",
    "file_sha256",
]
