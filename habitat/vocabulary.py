"""The visual vocabulary: RootSIFT descriptors of the dive clustered into words (MiniBatchKMeans), and each image's
bag of words (how many of its descriptors fall nearest each word)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from habitat.config import HabitatConfig

logger = logging.getLogger(__name__)

_BATCH_SIZE = 2048
"""MiniBatchKMeans batch: scikit-learn advises at least 256 x cores; larger batches give steadier centres."""


def _check_descriptors(d: np.ndarray, what: str = "descriptors") -> np.ndarray:
    d = np.asarray(d)
    if d.ndim != 2 or d.shape[1] != 128:
        raise ValueError(f"{what} must have shape (N, 128), got {d.shape}")
    return d


@dataclass(frozen=True)
class Vocabulary:
    """Visual words: the cluster centres of RootSIFT descriptors."""

    words: np.ndarray
    """(V, 128) float32 word centres, in RootSIFT space."""

    def __post_init__(self) -> None:
        w = np.asarray(self.words)
        if w.ndim != 2 or w.shape[1] != 128 or len(w) == 0:
            raise ValueError(f"words must have shape (V, 128) with V >= 1, got {w.shape}")

    def __len__(self) -> int:
        return len(self.words)

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """(N,) int index of the nearest word (Euclidean) of each RootSIFT descriptor (N, 128)."""
        from sklearn.metrics import pairwise_distances_argmin

        d = _check_descriptors(descriptors)
        if len(d) == 0:
            return np.zeros(0, dtype=np.int64)
        # Raw SIFT (L2 norm about 512) against RootSIFT words (norm <= 1) would all land on the largest word
        norm = float(np.median(np.linalg.norm(d, axis=1)))
        if norm > 10.0:
            raise ValueError(f"descriptors have median L2 norm {norm:.0f}: pass RootSIFT (root_sift(sift)), "
                             "as the vocabulary was learned on")
        # KMeans.predict's rule (nearest centre), from the words alone so a vocabulary read back from disk works
        return pairwise_distances_argmin(d.astype(np.float32), np.asarray(self.words, dtype=np.float32))

    def histogram(self, descriptors: np.ndarray) -> np.ndarray:
        """(V,) float64 counts of the descriptors (N, 128 RootSIFT) nearest each word; sums to N."""
        return np.bincount(self.assign(descriptors), minlength=len(self)).astype(np.float64)


def sample_descriptors(descriptor_sets: Sequence[np.ndarray], max_per_set: int, seed: int) -> np.ndarray:
    """At most `max_per_set` rows of each (N_i, 128) set (a seeded random choice without replacement), stacked."""
    rng = np.random.default_rng(seed)
    chosen = []
    for i, d in enumerate(descriptor_sets):
        d = _check_descriptors(d, f"descriptor_sets[{i}]")
        if max_per_set > 0 and len(d) > max_per_set:
            d = d[np.sort(rng.choice(len(d), max_per_set, replace=False))]
        chosen.append(d.astype(np.float32, copy=False))
    return np.concatenate(chosen) if chosen else np.zeros((0, 128), np.float32)


def learn_vocabulary(descriptor_sets: Sequence[np.ndarray], cfg: HabitatConfig) -> Vocabulary:
    """Learn `cfg.vocabulary_words` words from the images' RootSIFT descriptors with MiniBatchKMeans (seeded).

    Args:
        descriptor_sets: one (N_i, 128) RootSIFT array per image (N_i may be 0); at most
            cfg.max_descriptors_per_image of each are used, so feature-rich images do not outvote the others.
    Returns:
        The Vocabulary; fewer words than asked (with a warning) when the dive has fewer distinct descriptors.
    """
    from sklearn.cluster import MiniBatchKMeans

    if cfg.vocabulary_words < 1:
        raise ValueError(f"vocabulary_words must be >= 1, got {cfg.vocabulary_words}")
    data = sample_descriptors(descriptor_sets, cfg.max_descriptors_per_image, cfg.seed)
    n_distinct = len(np.unique(data, axis=0)) if len(data) else 0
    if n_distinct == 0:
        raise ValueError("no descriptors to learn a vocabulary from (every descriptor set is empty)")
    words = min(cfg.vocabulary_words, n_distinct)
    if words < cfg.vocabulary_words:
        logger.warning("vocabulary: %d distinct descriptors, fewer than the %d words asked: learning %d words",
                       n_distinct, cfg.vocabulary_words, words)
    km = MiniBatchKMeans(n_clusters=words, batch_size=_BATCH_SIZE, n_init=3, max_iter=100,
                         random_state=cfg.seed).fit(data)
    logger.debug("vocabulary: %d words from %d descriptors of %d images (inertia %.3g)", words, len(data),
                 len(descriptor_sets), km.inertia_)
    return Vocabulary(words=km.cluster_centers_.astype(np.float32))
