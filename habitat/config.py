"""Typed configuration of habitat classification (section `habitat` of the pipeline Config)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HabitatConfig:
    """The `habitat.*` settings: image descriptors, the visual vocabulary and its topics, the supervised classifiers
    with their cross-validation, the unsupervised clusters and the class map."""

    enabled: bool = True
    """Run habitat classification as part of `seafloor process`."""
    image_max_px: int = 320
    """Long side of the image the colour and texture statistics are computed on (images are resized to it, so the
    statistics' spatial scales are the same in every image)."""
    max_descriptors_per_image: int = 300
    """At most this many SIFT descriptors of each image (chosen at random, seeded) are used to learn the vocabulary,
    so that feature-rich images do not dominate the words."""
    vocabulary_words: int = 200
    """Visual words (MiniBatchKMeans clusters of RootSIFT descriptors)."""
    topics: int = 12
    """Topics of the latent Dirichlet allocation fitted to the images' word counts."""
    clusters: int = 5
    """K-means clusters of the unsupervised classification (five in Williams et al. 2010)."""
    cv_folds: int = 10
    """Folds of the stratified cross-validation of each classifier (reduced to the smallest class's count)."""
    knn_k: int = 5
    """Neighbours of the K-nearest-neighbour classifier."""
    svm_c: float = 10.0
    """Regularisation C of the RBF support vector machine (larger: fewer training errors, a more complex boundary)."""
    tree_max_depth: int = 8
    """Depth limit of the decision tree (deeper trees overfit the few labelled images)."""
    seed: int = 0
    """Seed of every random step (descriptor subsampling, vocabulary, topics, folds, classifiers, clusters)."""
    map_resolution_m: float = 0.5
    """Cell size of the class map."""
    labels_csv: str = ""
    """Expert labels (image name, class), relative to the dive folder or absolute; "" = `DIVE/labels.csv` when it
    exists, else no labels (clusters only)."""
