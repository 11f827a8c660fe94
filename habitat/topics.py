"""Topic proportions of the images' bags of words: latent Dirichlet allocation (Blei et al. 2003), the probabilistic
topic model Pizarro et al. (2009) and Williams et al. (2010) use to summarise each image as a mixture of a few topics."""

from __future__ import annotations

import logging

import numpy as np

from habitat.config import HabitatConfig

logger = logging.getLogger(__name__)

_MAX_ITER = 25
"""Passes of batch variational Bayes over the fitted images (scikit-learn's default is 10)."""
MAX_FIT_IMAGES = 1000
"""Most images the topics are fitted on (a seeded random choice; the others are only transformed): scikit-learn's
E-step is a Python loop over the images, which every pass repeats."""


def _check_histograms(histograms: np.ndarray) -> np.ndarray:
    h = np.asarray(histograms, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] == 0 or h.shape[1] == 0:
        raise ValueError(f"histograms must have shape (n, V) with n, V >= 1, got {h.shape}")
    if not np.isfinite(h).all() or (h < 0).any():
        raise ValueError("histograms must hold finite non-negative word counts")
    return h


def _proportions(model, h: np.ndarray) -> np.ndarray:
    theta = model.transform(h)
    # transform already normalises; renormalise so the rows sum to 1 to the last bit
    return theta / theta.sum(axis=1, keepdims=True)


def fit_topics(histograms: np.ndarray, cfg: HabitatConfig, *, max_iter: int = _MAX_ITER,
               max_fit_images: int = MAX_FIT_IMAGES) -> tuple[np.ndarray, object]:
    """Fit `cfg.topics` topics to the word counts and give each image's topic proportions.

    Args:
        histograms: (n, V) word counts per image (Vocabulary.histogram); an image without words gets the prior's
            even mixture. The topics are learned from at most max_fit_images of them (all when 0).
    Returns:
        (n, T) float64 topic proportions (rows sum to 1), and the fitted sklearn LatentDirichletAllocation
        (`apply_topics` gives the proportions of other images).
    """
    from sklearn.decomposition import LatentDirichletAllocation

    h = _check_histograms(histograms)
    if cfg.topics < 1:
        raise ValueError(f"topics must be >= 1, got {cfg.topics}")
    # Batch learning sees all images in every pass: the result depends on the seed only, not on the order of images
    fit_rows = h
    if 0 < max_fit_images < len(h):
        pick = np.random.default_rng(cfg.seed).choice(len(h), max_fit_images, replace=False)
        fit_rows = h[np.sort(pick)]
    model = LatentDirichletAllocation(n_components=cfg.topics, learning_method="batch", max_iter=max_iter,
                                      random_state=cfg.seed).fit(fit_rows)
    if logger.isEnabledFor(logging.DEBUG):  # perplexity costs one more pass over the counts
        logger.debug("topics: %d topics fitted on %d images x %d words, perplexity %.1f", cfg.topics,
                     *fit_rows.shape, model.perplexity(fit_rows))
    return _proportions(model, h), model


def apply_topics(model, histograms: np.ndarray) -> np.ndarray:
    """(n, T) topic proportions of word counts (n, V) under a model fitted by `fit_topics`."""
    h = _check_histograms(histograms)
    if h.shape[1] != model.components_.shape[1]:
        raise ValueError(f"histograms must have shape (n, {model.components_.shape[1]}), got {h.shape}")
    return _proportions(model, h)
