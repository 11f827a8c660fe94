"""An RBF support vector machine with Platt-scaled class probabilities, as a scikit-learn classifier.

SVC(probability=True) fits Platt's sigmoid inside libsvm; scikit-learn deprecates that in favour of
CalibratedClassifierCV, which is what this wraps. It is a module of its own (importing scikit-learn at import time,
so the class pickles) that habitat.classify imports only when an SVM is asked for."""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

CALIBRATION_FOLDS = 5
"""Folds of the sigmoid fit, as libsvm's own Platt scaling (fewer when the smallest class has fewer images)."""


class PlattSVC(ClassifierMixin, BaseEstimator):
    """RBF SVC whose probabilities come from a sigmoid fitted on out-of-fold decision values (Platt 1999), with as
    many stratified folds as the smallest training class allows (at most CALIBRATION_FOLDS); the SVC itself is
    fitted on all training images. A class with one training image leaves nothing to calibrate on: then the
    probabilities are a softmax of the decision values (ordered as they are, not calibrated). `predict` is the most
    probable class, so it agrees with `predict_proba`."""

    def __init__(self, C: float = 1.0, random_state: int | None = None):
        self.C = C
        self.random_state = random_state

    def fit(self, X, y):
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.model_selection import StratifiedKFold
        from sklearn.svm import SVC

        _, counts = np.unique(y, return_counts=True)
        svc = SVC(C=self.C, kernel="rbf", gamma="scale", random_state=self.random_state)
        inner = int(min(CALIBRATION_FOLDS, counts.min()))
        self.calibrated_ = inner >= 2
        if self.calibrated_:
            cv = StratifiedKFold(inner, shuffle=True, random_state=self.random_state)
            self.model_ = CalibratedClassifierCV(svc, method="sigmoid", cv=cv, ensemble=False).fit(X, y)
        else:
            self.model_ = svc.fit(X, y)
        self.classes_ = self.model_.classes_
        return self

    def predict_proba(self, X) -> np.ndarray:
        if self.calibrated_:
            return self.model_.predict_proba(X)
        d = self.model_.decision_function(X)
        if d.ndim == 1:  # two classes: one decision value, positive for classes_[1]
            d = np.stack([-d, d], axis=1)
        e = np.exp(d - d.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def predict(self, X) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]
