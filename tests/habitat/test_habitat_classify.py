"""Classifiers with cross-validation, and the unsupervised clusters."""

import logging
import pickle

import numpy as np
import pytest

from habitat.classify import CLASSIFIERS, ClassifierScore, best, cross_validate, fit_predict, make_classifier
from habitat.cluster import cluster
from habitat.config import HabitatConfig


def test_cross_validate_separates_blobs(blobs):
    x, labels, _ = blobs
    scores = cross_validate(x, labels, HabitatConfig())
    assert [s.name for s in scores] == list(CLASSIFIERS)
    for s in scores:
        assert s.accuracy_mean >= 0.97, (s.name, s.accuracy_mean)
        assert 0 <= s.accuracy_std < 0.1 and s.folds == 10 and not s.warnings
        assert s.classes == ["a", "b", "c", "d"]
        assert s.confusion.shape == (4, 4) and s.confusion.dtype.kind == "i"
        np.testing.assert_array_equal(s.confusion.sum(axis=1), [40, 40, 40, 40])  # rows: true classes
        assert s.predicted.shape == (160,) and set(s.predicted) <= set(s.classes)
        assert np.trace(s.confusion) == (s.predicted == labels).sum()


def test_cross_validate_is_deterministic(blobs):
    x, labels, _ = blobs
    noisy = x + np.random.default_rng(5).normal(0, 6, x.shape)  # some errors, so that the folds matter
    a = cross_validate(noisy, labels, HabitatConfig(seed=4))
    b = cross_validate(noisy, labels, HabitatConfig(seed=4))
    for s, t in zip(a, b):
        assert s.accuracy_mean == t.accuracy_mean
        np.testing.assert_array_equal(s.predicted, t.predicted)


def test_small_class_reduces_the_folds_with_a_warning(blobs, caplog):
    x, labels, _ = blobs
    keep = np.r_[0:40, 40:44, 80:160]  # class "b" has 4 labelled images
    with caplog.at_level(logging.WARNING, logger="habitat.classify"):
        scores = cross_validate(x[keep], labels[keep], HabitatConfig(cv_folds=10))
    assert all(s.folds == 4 for s in scores)
    assert "4 folds instead of 10" in scores[0].warnings[0] and "'b' (4)" in scores[0].warnings[0]
    assert "4 folds instead of 10" in caplog.text
    assert scores[0].confusion.sum(axis=1)[1] == 4


def test_single_labelled_image_of_a_class_is_reported(blobs):
    x, labels, _ = blobs
    keep = np.r_[0:40, 40:41, 80:120]
    scores = cross_validate(x[keep], labels[keep], HabitatConfig(), classifiers=("lda", "knn", "svm"))
    assert all(s.folds == 2 for s in scores)
    assert any("one labelled image" in w and "'b'" in w for w in scores[0].warnings)
    assert scores[0].confusion.shape == (3, 3)


def test_single_class_is_an_error():
    with pytest.raises(ValueError, match="single class"):
        cross_validate(np.zeros((10, 3)), np.array(["sand"] * 10), HabitatConfig())
    with pytest.raises(ValueError, match="single class"):
        fit_predict("knn", np.zeros((10, 3)), np.array(["sand"] * 10), np.zeros((4, 3)), HabitatConfig())


def test_shapes_are_checked(blobs):
    x, labels, _ = blobs
    with pytest.raises(ValueError, match=r"labels must have shape \(160,\)"):
        cross_validate(x, labels[:-1], HabitatConfig())
    with pytest.raises(ValueError, match=r"features must have shape \(n, F\)"):
        cross_validate(x[:, 0], labels, HabitatConfig())
    with pytest.raises(ValueError, match=r"features_all must have shape \(n_all, 6\)"):
        fit_predict("lda", x, labels, x[:, :5], HabitatConfig())
    with pytest.raises(ValueError, match="unknown classifier"):
        make_classifier("forest", HabitatConfig())


@pytest.mark.parametrize("name", CLASSIFIERS)
def test_fit_predict_classifies_unseen_images(name, blobs):
    x, labels, _ = blobs
    train = np.arange(160) % 5 == 0  # a fifth labelled
    predicted, probability = fit_predict(name, x[train], labels[train], x, HabitatConfig())
    assert predicted.shape == (160,) and probability.shape == (160,)
    assert set(predicted) <= {"a", "b", "c", "d"}
    assert ((probability >= 0) & (probability <= 1)).all()
    assert (predicted[~train] == labels[~train]).mean() >= 0.95
    assert probability.mean() > 0.5


def test_svm_probabilities_are_calibrated_and_it_pickles(blobs):
    x, labels, _ = blobs
    model = make_classifier("svm", HabitatConfig()).fit(x, labels)
    proba = model.predict_proba(x)
    np.testing.assert_allclose(proba.sum(axis=1), 1)
    assert (model.classes_[proba.argmax(axis=1)] == model.predict(x)).mean() > 0.95
    again = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(again.predict(x), model.predict(x))
    # one training image of a class: nothing to calibrate on, probabilities from the decision values
    keep = np.r_[0:40, 40:41, 80:120]
    _, p = fit_predict("svm", x[keep], labels[keep], x, HabitatConfig())
    assert ((p >= 0) & (p <= 1)).all()


def test_best_takes_the_highest_accuracy():
    def s(name, m, sd):
        return ClassifierScore(name, m, sd, np.zeros((2, 2), int), ["a", "b"], np.array(["a"]))

    assert best([s("lda", 0.8, 0.1), s("svm", 0.9, 0.2), s("knn", 0.9, 0.1)]).name == "knn"
    with pytest.raises(ValueError):
        best([])


def test_cluster_recovers_blobs(blobs):
    from sklearn.metrics import adjusted_rand_score

    x, _, truth = blobs
    ids, pcs = cluster(x, HabitatConfig(clusters=4))
    assert ids.shape == (160,) and set(ids) == {0, 1, 2, 3}
    assert adjusted_rand_score(truth, ids) >= 0.9
    assert pcs.shape == (160, 2) and np.isfinite(pcs).all()
    assert pcs[:, 0].var() >= pcs[:, 1].var()
    np.testing.assert_array_equal(cluster(x, HabitatConfig(clusters=4))[0], ids)


def test_cluster_validates_and_handles_one_feature():
    ids, pcs = cluster(np.r_[np.zeros(10), np.ones(10)][:, None], HabitatConfig(clusters=2))
    assert len(set(ids[:10])) == 1 and ids[0] != ids[-1]
    np.testing.assert_array_equal(pcs[:, 1], 0)
    with pytest.raises(ValueError, match="n >= clusters = 5"):
        cluster(np.zeros((3, 2)), HabitatConfig(clusters=5))
    with pytest.raises(ValueError, match=r"\(n, F\)"):
        cluster(np.zeros(8), HabitatConfig(clusters=2))
