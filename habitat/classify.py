"""Supervised habitat classification: the four classifiers Williams et al. (2010, section 3.3) compare, scored by
stratified K-fold cross-validation on the expert-labelled images, and the chosen one applied to every image."""

from __future__ import annotations

import logging
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from habitat.config import HabitatConfig

logger = logging.getLogger(__name__)

CLASSIFIERS = ("decision_tree", "lda", "knn", "svm")
"""A decision tree, linear discriminant analysis, K nearest neighbours and an RBF support vector machine."""

@dataclass
class ClassifierScore:
    """One classifier's cross-validation on the labelled images."""

    name: str
    """One of CLASSIFIERS."""
    accuracy_mean: float
    """Mean over the folds of the share of a fold's images classified right."""
    accuracy_std: float
    """Standard deviation of the fold accuracies."""
    confusion: np.ndarray
    """(C, C) int: row = true class, column = predicted class, in the order of `classes`."""
    classes: list[str]
    """The label classes, sorted."""
    predicted: np.ndarray
    """(n_labelled,) str out-of-fold prediction of each labelled image (its class when it was in the test fold)."""
    folds: int = 0
    """Folds used (cfg.cv_folds, or fewer when a class has fewer labelled images)."""
    warnings: list[str] = field(default_factory=list)
    """What the cross-validation had to change (fewer folds, a class too small to be tested), for the report."""


def make_classifier(name: str, cfg: HabitatConfig, *, n_train: int | None = None, probability: bool = True):
    """A fresh scikit-learn classifier `name` (one of CLASSIFIERS) with the settings of `cfg`.

    KNN and the SVM measure distances and LDA's shrinkage assumes commensurate columns, so they standardise the
    features first (a StandardScaler inside the Pipeline, fitted on the training images only); the tree splits
    one column at a time and needs none. `n_train` (the fewest training images a fit will see) caps KNN's k;
    probability=False spares the SVM its probability calibration (its predictions are the same).
    """
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.tree import DecisionTreeClassifier

    if name == "decision_tree":
        return DecisionTreeClassifier(max_depth=cfg.tree_max_depth, random_state=cfg.seed)
    if name == "lda":
        # Ledoit-Wolf shrinkage of the shared covariance: there are few labelled images per feature, and the
        # topic proportions sum to 1 (a singular covariance without it)
        return make_pipeline(StandardScaler(), LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto"))
    if name == "knn":
        k = cfg.knn_k if n_train is None else max(1, min(cfg.knn_k, n_train))
        return make_pipeline(StandardScaler(), KNeighborsClassifier(n_neighbors=k))
    if name == "svm":
        from habitat.platt import PlattSVC

        return make_pipeline(StandardScaler(), PlattSVC(C=cfg.svm_c, random_state=cfg.seed,
                                                        probability=probability))
    raise ValueError(f"unknown classifier {name!r}; expected one of {', '.join(CLASSIFIERS)}")


def _check_labelled(features: np.ndarray, labels, what: str = "features") -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"{what} must have shape (n, F) with n >= 1, got {x.shape}")
    if y.shape != (len(x),):
        raise ValueError(f"labels must have shape ({len(x)},), got {y.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what} must be finite")
    y = y.astype(str)
    classes = np.unique(y)
    if len(classes) < 2:
        raise ValueError(f"labels hold a single class ({classes[0]!r}): a classifier needs at least two")
    return x, y


@contextmanager
def _small_class_warnings_reported():
    """Silence scikit-learn's warnings about a class smaller than the folds (StratifiedKFold) or with one image
    (LDA's covariance of that class): cross_validate reports those cases in its own words."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The least populated class", category=UserWarning)
        warnings.filterwarnings("ignore", message="Only one sample available", category=UserWarning)
        yield


def cross_validate(features: np.ndarray, labels, cfg: HabitatConfig, *,
                   classifiers: tuple[str, ...] = CLASSIFIERS) -> list[ClassifierScore]:
    """Stratified K-fold cross-validation (cfg.cv_folds, shuffled with cfg.seed) of each classifier.

    Every classifier sees the same folds. A class with fewer labelled images than folds cannot appear in every
    test fold: the folds are reduced to its count (at least 2), with a warning in the log and in each score.

    Args:
        features: (n, F) features of the labelled images (image_features).
        labels: (n,) their classes (str).
    Returns:
        One ClassifierScore per classifier, in the order of `classifiers`.
    """
    from sklearn.metrics import accuracy_score, confusion_matrix
    from sklearn.model_selection import StratifiedKFold, cross_val_predict

    x, y = _check_labelled(features, labels)
    classes, counts = np.unique(y, return_counts=True)
    if cfg.cv_folds < 2:
        raise ValueError(f"cv_folds must be >= 2, got {cfg.cv_folds}")
    notes = []
    smallest = int(counts.min())
    folds = max(2, min(cfg.cv_folds, smallest))
    if folds < cfg.cv_folds:
        small = ", ".join(f"{str(c)!r} ({k})" for c, k in zip(classes, counts) if k < cfg.cv_folds)
        notes.append(f"{folds} folds instead of {cfg.cv_folds}: classes with fewer labelled images than folds: "
                     f"{small}")
    if smallest < 2:
        single = ", ".join(repr(str(c)) for c, k in zip(classes, counts) if k < 2)
        notes.append(f"classes with one labelled image are never in a training fold when tested: {single}")
    for note in notes:
        logger.warning("cross-validation: %s", note)

    with _small_class_warnings_reported():
        splits = list(StratifiedKFold(folds, shuffle=True, random_state=cfg.seed).split(x, y))
    n_train = min(len(train) for train, _ in splits)

    scores = []
    for name in classifiers:
        model = make_classifier(name, cfg, n_train=n_train, probability=False)
        with _small_class_warnings_reported():
            predicted = cross_val_predict(model, x, y, cv=splits)
        fold_acc = np.array([accuracy_score(y[test], predicted[test]) for _, test in splits])
        scores.append(ClassifierScore(
            name=name, accuracy_mean=float(fold_acc.mean()), accuracy_std=float(fold_acc.std()),
            confusion=confusion_matrix(y, predicted, labels=classes).astype(np.int64),
            classes=[str(c) for c in classes], predicted=predicted.astype(str), folds=folds, warnings=list(notes)))
        logger.debug("cross-validation: %s %.3f +- %.3f over %d folds", name, fold_acc.mean(), fold_acc.std(), folds)
    return scores


def best(scores: list[ClassifierScore]) -> ClassifierScore:
    """The score with the highest mean accuracy (ties: the smaller spread, then the earlier in the list)."""
    if not scores:
        raise ValueError("no classifier scores to choose from")
    return min(enumerate(scores), key=lambda t: (-t[1].accuracy_mean, t[1].accuracy_std, t[0]))[1]


def fit_predict(name: str, features_labelled: np.ndarray, labels, features_all: np.ndarray,
                cfg: HabitatConfig) -> tuple[np.ndarray, np.ndarray]:
    """Train classifier `name` on all labelled images and classify every image.

    Args:
        features_labelled: (n_labelled, F); labels: (n_labelled,) str; features_all: (n_all, F).
    Returns:
        (n_all,) str predicted class, and (n_all,) float64 the classifier's probability of that class, in [0, 1].
    """
    x, y = _check_labelled(features_labelled, labels, "features_labelled")
    x_all = np.asarray(features_all, dtype=np.float64)
    if x_all.ndim != 2 or x_all.shape[1] != x.shape[1]:
        raise ValueError(f"features_all must have shape (n_all, {x.shape[1]}), got {x_all.shape}")
    if not np.isfinite(x_all).all():
        raise ValueError("features_all must be finite")
    with _small_class_warnings_reported():
        model = make_classifier(name, cfg, n_train=len(x)).fit(x, y)
    if len(x_all) == 0:
        return np.zeros(0, dtype=y.dtype), np.zeros(0)
    # The class is the classifier's own prediction, the rule cross_validate scored (for the SVM its vote, which
    # now and then differs from the most probable class); the probability is the one it gives that class
    predicted = np.asarray(model.predict(x_all)).astype(str)
    proba = model.predict_proba(x_all)
    column = np.searchsorted(np.asarray(model.classes_).astype(str), predicted)
    return predicted, np.clip(proba[np.arange(len(predicted)), column], 0.0, 1.0)
