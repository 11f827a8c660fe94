"""seafloor: habitat classification of the survey images (visual words, topics, classifiers, clusters, class maps)."""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
