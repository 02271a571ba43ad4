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
