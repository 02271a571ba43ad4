"""How well a discriminator's scores separate real from fake inputs, whatever its threshold.

Accuracy at logit 0 cannot show a shortcut in a discriminator that calls every held-out input real (or
fake): its accuracy is 0.5 with and without the border. The area under the ROC curve, the probability that
a random real input scores above a random fake one, is free of that threshold: 0.5 = the scores do not
rank real above fake, 1 = every real above every fake.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata


def real_fake_auc(real_scores, fake_scores) -> float:
    """Area under the ROC curve of real (positive) against fake scores; ties count one half.

    Computed as the Mann-Whitney U statistic from average ranks.

    Args:
        real_scores: array-like of any shape, the discriminator's logits (or probabilities) on real inputs.
        fake_scores: array-like of any shape, the same on fake inputs.

    Return:
        AUC in [0, 1]; NaN when either side is empty.
    """
    real = np.asarray(real_scores, dtype=np.float64).ravel()
    fake = np.asarray(fake_scores, dtype=np.float64).ravel()
    if real.size == 0 or fake.size == 0:
        return float("nan")
    rank_sum = rankdata(np.concatenate([real, fake]))[: real.size].sum()  # 1-based, ties share their mean
    return float((rank_sum - real.size * (real.size + 1) / 2.0) / (real.size * fake.size))


def separation(real, fake, real_no_border, fake_no_border, shifted_real) -> dict[str, float]:
    """How a discriminator's logits (array-likes, any shape; > 0 means "real") separate its real from
    its fake inputs: the one computation behind training's validation (``d_acc``, ``d_auc``, ...) and
    the report's discriminator figures.

    ``accuracy`` is the mean of the hit rates on real (logit > 0) and on fake (logit < 0) inputs;
    ``*_no_border`` the same on the inputs with the out-of-view border zeroed in both (a discriminator
    that separates them by the border loses that accuracy when it is removed); ``auc*`` the same free
    of the threshold (:func:`real_fake_auc`), which still shows a border shortcut when it calls every
    input real. ``shifted_real`` are the real targets resampled half a pixel: they reconstruct the
    target exactly, with a warp's blur, so a discriminator that judges reconstruction calls them real
    and ranks them above the fakes (``auc_shifted`` > 0.5), one that judges blur below them.
    """
    scores = (real, fake, real_no_border, fake_no_border, shifted_real)
    r, f, rv, fv, sh = (np.asarray(x, dtype=np.float64).ravel() for x in scores)
    return {
        "accuracy": _accuracy(r, f),
        "real_accuracy": float((r > 0).mean()),
        "fake_accuracy": float((f < 0).mean()),
        "accuracy_no_border": _accuracy(rv, fv),
        "real_accuracy_no_border": float((rv > 0).mean()),
        "fake_accuracy_no_border": float((fv < 0).mean()),
        "auc": real_fake_auc(r, f),
        "auc_no_border": real_fake_auc(rv, fv),
        "shifted_real_called_real": float((sh > 0).mean()),
        "auc_shifted": real_fake_auc(sh, f),
    }


def _accuracy(real: np.ndarray, fake: np.ndarray) -> float:
    return 0.5 * (float((real > 0).mean()) + float((fake < 0).mean()))
