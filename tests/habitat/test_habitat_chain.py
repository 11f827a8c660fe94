"""The whole chain on the synthetic textures: SIFT -> RootSIFT words -> topics, + statistics -> classify, cluster."""

import numpy as np

from habitat.classify import best, cross_validate, fit_predict
from habitat.cluster import cluster
from habitat.config import HabitatConfig
from habitat.descriptors import image_statistics, root_sift
from habitat.features import image_features
from habitat.topics import fit_topics
from habitat.vocabulary import learn_vocabulary


def test_chain_classifies_and_clusters_textures(textures):
    import cv2
    from sklearn.metrics import adjusted_rand_score

    images, labels = textures
    cfg = HabitatConfig(vocabulary_words=40, topics=6, clusters=4, cv_folds=5, max_descriptors_per_image=100)
    sift = cv2.SIFT_create(nfeatures=200)
    descriptors = []
    for im in images:
        grey = cv2.cvtColor((im * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
        _, d = sift.detectAndCompute(grey, None)
        descriptors.append(root_sift(d if d is not None else np.zeros((0, 128), np.float32)))
    vocab = learn_vocabulary(descriptors, cfg)
    hist = np.array([vocab.histogram(d) for d in descriptors])
    np.testing.assert_array_equal(hist.sum(axis=1), [len(d) for d in descriptors])
    topics, _ = fit_topics(hist, cfg)
    stats = np.array([image_statistics(im) for im in images])
    features = image_features(hist, topics, stats)
    assert features.shape == (len(images), 6 + stats.shape[1])

    labelled = np.arange(len(images)) % 2 == 0
    chosen = best(cross_validate(features[labelled], labels[labelled], cfg))
    assert chosen.accuracy_mean >= 0.9
    predicted, probability = fit_predict(chosen.name, features[labelled], labels[labelled], features, cfg)
    assert (predicted[~labelled] == labels[~labelled]).mean() >= 0.9
    assert ((probability >= 0) & (probability <= 1)).all()

    ids, _ = cluster(features, cfg)
    assert adjusted_rand_score(labels, ids) >= 0.6
