"""The per-image feature vector the classifiers and the clustering see."""

from __future__ import annotations

import numpy as np


def standardise(values: np.ndarray) -> np.ndarray:
    """Columns of (n, F) shifted to zero mean and scaled to unit standard deviation over the n rows; constant
    columns become 0 (they separate nothing)."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"values must have shape (n, F), got {v.shape}")
    std = v.std(axis=0)
    return (v - v.mean(axis=0)) / np.where(std > 1e-12, std, 1.0) * (std > 1e-12)


def image_features(histograms: np.ndarray, topics: np.ndarray, statistics: np.ndarray, *,
                   include_words: bool = False) -> np.ndarray:
    """Classifier input: each image's topic proportions followed by its standardised colour and texture statistics.

    The topic proportions stay as they are: a mixture (non-negative, summing to 1) whose columns share one scale,
    and the low-dimensional summary of the words that Pizarro et al. (2009) classify. The statistics mix units
    (L*a*b* moments, histogram fractions, gradient magnitudes in grey levels per pixel, Gabor amplitudes), so each
    column is standardised over the dive: otherwise the columns with the widest numeric range would dominate the
    Euclidean distances of K-means and KNN and the margin of the SVM. The standardisation uses no labels.

    Args:
        histograms: (n, V) word counts (Vocabulary.histogram). Not part of the vector unless `include_words`
            (then as word frequencies, each row divided by its count): V words over a few hundred labelled images
            overfit, which is why the topics summarise them.
        topics: (n, T) topic proportions (fit_topics).
        statistics: (n, F_stats) image_statistics of each image.
    Returns:
        (n, T + F_stats) float64, or (n, T + F_stats + V) with include_words.
    """
    h = np.asarray(histograms, dtype=np.float64)
    t = np.asarray(topics, dtype=np.float64)
    s = np.asarray(statistics, dtype=np.float64)
    if h.ndim != 2:
        raise ValueError(f"histograms must have shape (n, V), got {h.shape}")
    n = len(h)
    if t.ndim != 2 or len(t) != n:
        raise ValueError(f"topics must have shape ({n}, T), got {t.shape}")
    if s.ndim != 2 or len(s) != n:
        raise ValueError(f"statistics must have shape ({n}, F_stats), got {s.shape}")
    if not (np.isfinite(t).all() and np.isfinite(s).all()):
        raise ValueError("topics and statistics must be finite")
    parts = [t, standardise(s)]
    if include_words:
        counts = h.sum(axis=1, keepdims=True)
        parts.append(h / np.where(counts > 0, counts, 1.0))
    return np.concatenate(parts, axis=1)
