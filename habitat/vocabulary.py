"""The visual vocabulary: RootSIFT descriptors of the dive clustered into words (MiniBatchKMeans), and each image's
bag of words (how many of its descriptors fall nearest each word)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from habitat.config import HabitatConfig

logger = logging.getLogger(__name__)

_BATCH_SIZE = 2048
"""MiniBatchKMeans batch: scikit-learn advises at least 256 x cores; larger batches give steadier centres."""
_ASSIGN_BATCH = 200_000
"""Descriptors assigned to words per call by Vocabulary.histograms (100 MB of float32)."""
MAX_DESCRIPTORS = 100_000
"""Most descriptors learn_vocabulary clusters (a few hundred per word are plenty for the centres): on a long dive
the per-image cap shrinks to keep within it."""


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
    model: object = field(default=None, repr=False, compare=False)
    """The fitted sklearn MiniBatchKMeans the words came from (None for words read back from a file)."""

    def __post_init__(self) -> None:
        w = np.asarray(self.words)
        if w.ndim != 2 or w.shape[1] != 128 or len(w) == 0:
            raise ValueError(f"words must have shape (V, 128) with V >= 1, got {w.shape}")

    def __len__(self) -> int:
        return len(self.words)

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """(N,) int index of the nearest word (Euclidean) of each RootSIFT descriptor (N, 128)."""
        d = _check_descriptors(descriptors)
        if len(d) == 0:
            return np.zeros(0, dtype=np.int64)
        # Raw SIFT (L2 norm about 512) against RootSIFT words (norm <= 1) would all land on the largest word
        norm = float(np.median(np.linalg.norm(d, axis=1)))
        if norm > 10.0:
            raise ValueError(f"descriptors have median L2 norm {norm:.0f}: pass RootSIFT (root_sift(sift)), "
                             "as the vocabulary was learned on")
        d = d.astype(np.float32, copy=False)
        if self.model is not None:
            return self.model.predict(d).astype(np.int64)
        from sklearn.metrics import pairwise_distances_argmin

        # the same nearest-centre rule as KMeans.predict, from the words alone
        return pairwise_distances_argmin(d, np.asarray(self.words, dtype=np.float32)).astype(np.int64)

    def histogram(self, descriptors: np.ndarray) -> np.ndarray:
        """(V,) float64 counts of the descriptors (N, 128 RootSIFT) nearest each word; sums to N."""
        return np.bincount(self.assign(descriptors), minlength=len(self)).astype(np.float64)

    def histograms(self, descriptor_sets: Sequence[np.ndarray]) -> np.ndarray:
        """(n, V) float64 `histogram` of each of n descriptor sets, assigned in one call per batch of sets (the
        nearest-word search costs a fixed overhead per call, which per-image calls pay n times)."""
        out = np.zeros((len(descriptor_sets), len(self)))
        batch: list[np.ndarray] = []
        owners: list[int] = []

        def flush() -> None:
            if batch:
                words = self.assign(np.concatenate(batch))
                first, last = owners[0], owners[-1]
                row = np.repeat(np.asarray(owners) - first, [len(b) for b in batch])
                counts = np.bincount(row * len(self) + words, minlength=(last - first + 1) * len(self))
                out[first:last + 1] += counts.reshape(-1, len(self))
                batch.clear()
                owners.clear()

        size = 0
        for i, d in enumerate(descriptor_sets):
            d = _check_descriptors(d, f"descriptor_sets[{i}]")
            if len(d):
                batch.append(d)
                owners.append(i)
                size += len(d)
            if size >= _ASSIGN_BATCH:
                flush()
                size = 0
        flush()
        return out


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


def learn_vocabulary(descriptor_sets: Sequence[np.ndarray], cfg: HabitatConfig, *,
                     max_descriptors: int = MAX_DESCRIPTORS) -> Vocabulary:
    """Learn `cfg.vocabulary_words` words from the images' RootSIFT descriptors with MiniBatchKMeans (seeded).

    Args:
        descriptor_sets: one (N_i, 128) RootSIFT array per image (N_i may be 0), read once in order (a lazy
            sequence that loads each image's descriptors works); at most cfg.max_descriptors_per_image of each are
            used, so feature-rich images do not outvote the others, and fewer on a dive of more than
            max_descriptors / cfg.max_descriptors_per_image images.
    Returns:
        The Vocabulary; fewer words than asked (with a warning) when the dive has fewer distinct descriptors.
    """
    from sklearn.cluster import MiniBatchKMeans

    if cfg.vocabulary_words < 1:
        raise ValueError(f"vocabulary_words must be >= 1, got {cfg.vocabulary_words}")
    per_image = cfg.max_descriptors_per_image
    if len(descriptor_sets) and max_descriptors > 0:
        per_image = max(1, min(per_image or max_descriptors, max_descriptors // len(descriptor_sets)))
    data = sample_descriptors(descriptor_sets, per_image, cfg.seed)
    # MiniBatchKMeans needs at least as many distinct points as clusters; counting them is a sort, done only
    # when the sample is small enough for that to be in doubt
    n_distinct = len(data) if len(data) >= 10 * cfg.vocabulary_words else len(np.unique(data, axis=0))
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
    return Vocabulary(words=km.cluster_centers_.astype(np.float32), model=km)
