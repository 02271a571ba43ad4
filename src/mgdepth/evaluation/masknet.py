"""MaskNet and discriminator on held-out snippets of a scene with true depth, poses and classes.

* Coverage (:mod:`mgdepth.evaluation.mask_coverage`): the fraction of out-of-view, occluded and
  moving-car pixels that MaskNet masks (M <= theta) and of visible static pixels it keeps (M > theta).
* Discriminator accuracy on its real/fake inputs as trained (Eq. (11), Eq. (13) and Eq. (14), or
  Eq. (16)), and on the same inputs with the out-of-view border zeroed in both. A discriminator that
  tells them apart by the border of the warp, not by the reconstruction, loses that accuracy when the
  border is removed; the area under the ROC curve of its logits shows the same free of the threshold
  (:mod:`mgdepth.evaluation.separability`), also when it calls every input real.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from mgdepth import losses
from mgdepth.data.classes import MOVING_CAR, read_class_map
from mgdepth.data.prepared import Scene, image_size, read_depth
from mgdepth.evaluation.depth import resize_bilinear
from mgdepth.evaluation.mask_coverage import PixelCategories, mask_coverage, pixel_categories
from mgdepth.evaluation.separability import separation
from mgdepth.geometry import half_pixel_shift
from mgdepth.io import read_image


@dataclass
class MaskNetEvaluation:
    coverage: dict[str, dict[str, float]]
    discriminator: dict[str, float] = field(default_factory=dict)  # empty without a discriminator
    n_pairs: int = 0
    example: tuple[np.ndarray, PixelCategories] | None = None  # (M, categories) of the middle pair


def _disc_inputs(pred, mode: str, theta: float) -> np.ndarray:
    """The discriminator's real, fake and half-pixel-shifted real inputs of one snippet, (3S,h,w,3), as
    training builds them (:func:`mgdepth.losses.masked_gan_inputs`)."""
    synthesized = torch.from_numpy(np.ascontiguousarray(pred.synthesized)).permute(0, 3, 1, 2)
    target = torch.from_numpy(np.ascontiguousarray(pred.target)).permute(2, 0, 1)[None].expand_as(synthesized)
    mask = torch.from_numpy(np.ascontiguousarray(pred.masks)).unsqueeze(1)
    real, fake = losses.masked_gan_inputs(target, synthesized, mask, mode, theta)
    shifted, _ = losses.masked_gan_inputs(half_pixel_shift(target), synthesized, mask, mode, theta)
    return torch.cat([real, fake, shifted]).permute(0, 2, 3, 1).numpy()


def evaluate_masknet(model, scene: Scene, n_snippets: int = 16) -> MaskNetEvaluation | None:
    """None when the scene lacks what is needed (depth, poses) or the model has no MaskNet."""
    if not model.config.use_mask or scene.poses is None or any(p is None for p in scene.depth_paths):
        return None
    stride = model.config.frame_stride  # the snippets the model was trained on
    half = (model.sequence_length // 2) * stride
    n = len(scene.frames)
    if n < 2 * half + 1:
        return None
    centres = np.unique(np.linspace(half, n - 1 - half, min(n_snippets, n - 2 * half)).round().astype(int))
    hw = image_size(scene.frames[0])
    theta = float(model.config.theta)
    masks, cats = [], []
    real_l, fake_l, real_nb, fake_nb, shifted_l = [], [], [], [], []
    example = None
    for c in centres:
        idx = [c + k for k in range(-half, half + 1, stride) if k != 0]
        pred = model.predict_masks(
            read_image(scene.frames[c]), [read_image(scene.frames[i]) for i in idx], scene.intrinsics
        )
        depth_t = read_depth(scene.depth_paths[c], hw)
        cls_path = scene.class_paths[c] if scene.class_paths else None
        moving = read_class_map(cls_path, hw) == MOVING_CAR if cls_path is not None else None
        for s, i in enumerate(idx):
            T = np.linalg.inv(scene.poses[i]) @ scene.poses[c]  # target -> source
            cat = pixel_categories(depth_t, read_depth(scene.depth_paths[i], hw), T, scene.intrinsics, moving)
            m = pred.masks[s]
            if m.shape != hw:
                m = resize_bilinear(m, hw)
            masks.append(m)
            cats.append(cat)
            # The figure shows the middle snippet's pair with the most out-of-view pixels.
            if c == centres[len(centres) // 2] and (
                example is None or cat.out_of_view.sum() > example[1].out_of_view.sum()
            ):
                example = (m, cat)
        if model.discriminator is not None:
            real, fake, shifted = np.split(_disc_inputs(pred, model.config.mask_processing, theta), 3)
            v = pred.valid[..., None].astype(np.float32)
            logits = model.discriminate(np.concatenate([real, fake, real * v, fake * v, shifted]))
            r, f, rv, fv, sh = np.split(logits, 5)
            shifted_l.append(sh)
            real_l.append(r)
            fake_l.append(f)
            real_nb.append(rv)
            fake_nb.append(fv)
    disc = {}
    if real_l:
        logits = (real_l, fake_l, real_nb, fake_nb, shifted_l)
        disc = separation(*(np.concatenate(x) for x in logits))
    return MaskNetEvaluation(mask_coverage(masks, cats, theta), disc, len(masks), example)
