"""Vocabulary, topics and the classifier feature vector."""

import logging

import numpy as np
import pytest

from habitat.config import HabitatConfig
from habitat.descriptors import root_sift
from habitat.features import image_features, standardise
from habitat.topics import apply_topics, fit_topics
from habitat.vocabulary import Vocabulary, learn_vocabulary, sample_descriptors


def _descriptor_sets(n_sets=12, per_set=80, n_centres=6, seed=0):
    """RootSIFT descriptors around n_centres well-separated SIFT prototypes; set i draws from prototype i % n."""
    rng = np.random.default_rng(seed)
    prototypes = rng.gamma(0.3, 40.0, (n_centres, 128))
    sets = []
    for i in range(n_sets):
        sift = prototypes[i % n_centres] + rng.gamma(1.0, 1.0, (per_set, 128))
        sets.append(root_sift(sift))
    return sets


def test_vocabulary_histograms_count_every_descriptor():
    sets = _descriptor_sets()
    vocab = learn_vocabulary(sets, HabitatConfig(vocabulary_words=6, max_descriptors_per_image=50))
    assert vocab.words.shape == (6, 128) and vocab.words.dtype == np.float32 and len(vocab) == 6
    for d in sets:
        h = vocab.histogram(d)
        assert h.shape == (6,) and h.dtype == np.float64 and h.sum() == len(d)
        assert h.max() == len(d)  # one prototype per set: every descriptor on one word
    # sets drawn from different prototypes fall on different words
    assert len({int(np.argmax(vocab.histogram(d))) for d in sets[:6]}) == 6
    assert vocab.histogram(np.zeros((0, 128), np.float32)).sum() == 0


def test_vocabulary_is_seeded():
    sets = _descriptor_sets()
    cfg = HabitatConfig(vocabulary_words=10, max_descriptors_per_image=30, seed=3)
    np.testing.assert_array_equal(learn_vocabulary(sets, cfg).words, learn_vocabulary(sets, cfg).words)


def test_descriptor_subsampling_caps_each_set():
    sets = [np.ones((n, 128), np.float32) * i for i, n in enumerate((5, 400, 0, 301))]
    picked = sample_descriptors(sets, 300, seed=0)
    assert len(picked) == 5 + 300 + 0 + 300
    np.testing.assert_array_equal(np.bincount(picked[:, 0].astype(int)), [5, 300, 0, 300])


def test_vocabulary_with_fewer_descriptors_than_words_warns(caplog):
    sets = [root_sift(np.random.default_rng(0).random((8, 128)))]
    with caplog.at_level(logging.WARNING, logger="habitat.vocabulary"):
        vocab = learn_vocabulary(sets, HabitatConfig(vocabulary_words=20))
    assert len(vocab) == 8 and "fewer than the 20 words" in caplog.text


def test_vocabulary_rejects_raw_sift_and_bad_shapes():
    vocab = learn_vocabulary(_descriptor_sets(), HabitatConfig(vocabulary_words=4))
    with pytest.raises(ValueError, match="RootSIFT"):
        vocab.histogram(np.random.default_rng(0).integers(0, 160, (10, 128)).astype(np.float32))
    with pytest.raises(ValueError, match=r"\(N, 128\)"):
        vocab.histogram(np.zeros((3, 64)))
    with pytest.raises(ValueError, match=r"descriptor_sets\[1\].*\(N, 128\)"):
        learn_vocabulary([np.zeros((3, 128)), np.zeros((3, 5))], HabitatConfig())
    with pytest.raises(ValueError, match="no descriptors"):
        learn_vocabulary([np.zeros((0, 128))], HabitatConfig())
    with pytest.raises(ValueError, match=r"\(V, 128\)"):
        Vocabulary(words=np.zeros((3, 5)))


def _two_theme_counts(n=40, seed=0):
    """Images using words 0-9 (theme 0) or words 10-19 (theme 1)."""
    rng = np.random.default_rng(seed)
    theme = np.repeat([0, 1], n // 2)
    counts = np.zeros((n, 20))
    for i, t in enumerate(theme):
        counts[i, 10 * t: 10 * t + 10] = rng.multinomial(100, np.full(10, 0.1))
    return counts, theme


def test_topics_rows_sum_to_one_and_find_the_themes():
    counts, theme = _two_theme_counts()
    theta, model = fit_topics(counts, HabitatConfig(topics=2))
    assert theta.shape == (40, 2) and (theta >= 0).all()
    np.testing.assert_allclose(theta.sum(axis=1), 1.0, rtol=1e-12)
    dominant = theta.argmax(axis=1)
    assert len(set(dominant[theme == 0])) == 1 and len(set(dominant[theme == 1])) == 1
    assert dominant[0] != dominant[-1]
    np.testing.assert_allclose(apply_topics(model, counts), theta, atol=1e-6)
    again, _ = fit_topics(counts, HabitatConfig(topics=2))
    np.testing.assert_array_equal(again, theta)


def test_topics_of_an_empty_image_are_still_a_mixture():
    counts, _ = _two_theme_counts()
    counts[3] = 0
    theta, _ = fit_topics(counts, HabitatConfig(topics=3))
    assert theta[3].sum() == pytest.approx(1.0)


def test_topics_validate_input():
    with pytest.raises(ValueError, match=r"\(n, V\)"):
        fit_topics(np.zeros(5), HabitatConfig())
    with pytest.raises(ValueError, match="non-negative"):
        fit_topics(-np.ones((3, 4)), HabitatConfig())
    _, model = fit_topics(_two_theme_counts()[0], HabitatConfig(topics=2))
    with pytest.raises(ValueError, match=r"\(n, 20\)"):
        apply_topics(model, np.ones((2, 7)))


def test_image_features_are_topics_then_standardised_statistics():
    rng = np.random.default_rng(0)
    hist = rng.integers(0, 5, (30, 8)).astype(float)
    topics = rng.dirichlet(np.ones(3), 30)
    stats = np.c_[rng.normal(100, 20, 30), rng.random(30), np.full(30, 7.0)]
    f = image_features(hist, topics, stats)
    assert f.shape == (30, 6)
    np.testing.assert_array_equal(f[:, :3], topics)
    np.testing.assert_allclose(f[:, 3:5].mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(f[:, 3:5].std(axis=0), 1)
    np.testing.assert_array_equal(f[:, 5], 0)  # a constant statistic separates nothing
    words = image_features(hist, topics, stats, include_words=True)
    assert words.shape == (30, 14)
    np.testing.assert_allclose(words[:, 6:].sum(axis=1)[hist.sum(axis=1) > 0], 1)
    np.testing.assert_array_equal(standardise(stats), f[:, 3:])


def test_image_features_validate_shapes():
    with pytest.raises(ValueError, match=r"topics must have shape \(4, T\)"):
        image_features(np.zeros((4, 8)), np.zeros((3, 2)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match=r"statistics must have shape \(4, F_stats\)"):
        image_features(np.zeros((4, 8)), np.zeros((4, 2)), np.zeros(4))


def test_histograms_of_many_sets_match_one_by_one(monkeypatch):
    import habitat.vocabulary as hv

    sets = _descriptor_sets()
    sets[3] = sets[3][:0]
    learned = learn_vocabulary(sets, HabitatConfig(vocabulary_words=8))
    read_back = Vocabulary(words=learned.words)  # no sklearn model: nearest word from the words alone
    one_by_one = np.array([learned.histogram(d) for d in sets])
    np.testing.assert_array_equal(np.array([read_back.histogram(d) for d in sets]), one_by_one)
    monkeypatch.setattr(hv, "_ASSIGN_BATCH", 150)  # several batches
    np.testing.assert_array_equal(learned.histograms(sets), one_by_one)


def test_vocabulary_caps_the_descriptors_of_a_long_dive():
    sets = _descriptor_sets(n_sets=20, per_set=80)
    vocab = learn_vocabulary(sets, HabitatConfig(vocabulary_words=5), max_descriptors=200)  # 10 per image
    assert len(vocab) == 5


def test_topics_fitted_on_a_subset_still_cover_every_image():
    counts, theme = _two_theme_counts(n=60)
    theta, _ = fit_topics(counts, HabitatConfig(topics=2), max_fit_images=20)
    assert theta.shape == (60, 2)
    dominant = theta.argmax(axis=1)
    assert len(set(dominant[theme == 0])) == 1 and dominant[0] != dominant[-1]
