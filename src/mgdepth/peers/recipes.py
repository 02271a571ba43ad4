"""The learning rate each peer fine-tunes its own trained models with, read from its training code: where
a fine-tune of its converted model starts (``finetune_lr=auto``, docs/peer_models.md). Each peer starts a
fine-tune exactly as a training run, with the run's own lr and schedule, and fresh Adam moments."""

from __future__ import annotations

from dataclasses import dataclass

from mgdepth.peers import monodepth2, sc_depth, sc_sfmlearner


@dataclass(frozen=True)
class PublishedRecipe:
    """``lr`` for the whole fine-tune, or multiplied by ``drop_factor`` from ``drop_at`` (a fraction of
    the fine-tune's steps) on; ``where`` cites the peer's code."""

    lr: float
    where: str
    drop_at: float = 0.0  # 0 = constant
    drop_factor: float = 1.0


RECIPES: dict[str, PublishedRecipe] = {
    # train.py: --lr 1e-4 for Adam over both networks, no scheduler; --pretrained-disp/-pose fine-tune so.
    sc_sfmlearner.PEER: PublishedRecipe(1e-4, "SC-SfMLearner-Release train.py: --lr 1e-4, constant"),
    # options.py: --learning_rate 1e-4, --num_epochs 20, --scheduler_step_size 15; trainer.py: StepLR(...,
    # 0.1), stepped each epoch, also with --load_weights_folder: x 0.1 for the last 5 of 20 epochs.
    monodepth2.PEER: PublishedRecipe(
        1e-4, "monodepth2 options.py/trainer.py: --learning_rate 1e-4, x 0.1 at epoch 15 of 20",
        drop_at=15 / 20, drop_factor=0.1,
    ),
    # config.py --lr 1e-4 and every configs/v1..v3/*.txt: lr = 1e-4; configure_optimizers: Adam alone.
    sc_depth.PEER: PublishedRecipe(1e-4, "sc_depth_pl config.py and configs/v1-v3: lr = 1e-4, constant"),
}


def published_recipe(peer: str) -> PublishedRecipe | None:
    """The recipe of a converted model's ``origin["peer"]`` (SC-Depth's names its version: "SC-Depth v2"),
    or None for a peer not listed."""
    return RECIPES.get(peer.split(" ", 1)[0])


__all__ = ["RECIPES", "PublishedRecipe", "published_recipe"]
