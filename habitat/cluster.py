"""Unsupervised habitat classes: K-means on the standardised image features (five clusters in Williams et al. 2010),
with the first two principal components for the plot."""

from __future__ import annotations

import logging

import numpy as np

from habitat.config import HabitatConfig

logger = logging.getLogger(__name__)


def cluster(features: np.ndarray, cfg: HabitatConfig) -> tuple[np.ndarray, np.ndarray]:
    """K-means (cfg.clusters, seeded, 10 restarts) on the features standardised per column, and PCA of them.

    Standardising first gives every column the same say in K-means' Euclidean distance (the columns mix units).

    Args:
        features: (n, F) features of every image (image_features, or topic proportions alone), n >= cfg.clusters.
    Returns:
        (n,) int cluster ids in 0..cfg.clusters-1, and (n, 2) float64 scores on the first two principal components
        of the standardised features (the second is 0 when there is a single feature).
    """
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA
    from sklearn.preprocessing import StandardScaler

    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] == 0:
        raise ValueError(f"features must have shape (n, F) with F >= 1, got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("features must be finite")
    if cfg.clusters < 1:
        raise ValueError(f"clusters must be >= 1, got {cfg.clusters}")
    if len(x) < cfg.clusters:
        raise ValueError(f"features must have shape (n, F) with n >= clusters = {cfg.clusters}, got {x.shape}")
    z = StandardScaler().fit_transform(x)
    km = KMeans(n_clusters=cfg.clusters, n_init=10, random_state=cfg.seed).fit(z)
    pcs = np.zeros((len(z), 2))
    n_pc = min(2, z.shape[1], len(z))
    if n_pc:
        pcs[:, :n_pc] = PCA(n_components=n_pc, random_state=cfg.seed).fit_transform(z)
    logger.debug("cluster: %d images into %d clusters (inertia %.3g)", len(z), cfg.clusters, km.inertia_)
    return km.labels_.astype(np.int64), pcs
