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
    """RBF SVC (scikit-learn's SVC, one-vs-one votes) whose class probabilities come from sigmoids fitted on
    out-of-fold decision values (Platt 1999), with as many stratified folds as the smallest training class allows
    (at most CALIBRATION_FOLDS). As with SVC(probability=True), `predict` is the SVC's own vote and may now and then
    differ from the most probable class. A class with one training image leaves nothing to calibrate on: then the
    probabilities are a softmax of the decision values (ordered as they are, not calibrated). With
    probability=False (cross-validation, which needs the votes only) no calibration is fitted."""

    def __init__(self, C: float = 1.0, random_state: int | None = None, probability: bool = True):
        self.C = C
        self.random_state = random_state
        self.probability = probability

    def _svc(self):
        from sklearn.svm import SVC

        return SVC(C=self.C, kernel="rbf", gamma="scale", random_state=self.random_state)

    def fit(self, X, y):
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.model_selection import StratifiedKFold

        self.svc_ = self._svc().fit(X, y)
        self.classes_ = self.svc_.classes_
        self.calibration_ = None
        _, counts = np.unique(y, return_counts=True)
        inner = int(min(CALIBRATION_FOLDS, counts.min()))
        if self.probability and inner >= 2:
            cv = StratifiedKFold(inner, shuffle=True, random_state=self.random_state)
            self.calibration_ = CalibratedClassifierCV(self._svc(), method="sigmoid", cv=cv, ensemble=False).fit(X, y)
        return self

    def predict(self, X) -> np.ndarray:
        return self.svc_.predict(X)

    def predict_proba(self, X) -> np.ndarray:
        if self.calibration_ is not None:
            return self.calibration_.predict_proba(X)
        d = self.svc_.decision_function(X)
        if d.ndim == 1:  # two classes: one decision value, positive for classes_[1]
            d = np.stack([-d, d], axis=1)
        e = np.exp(d - d.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)
