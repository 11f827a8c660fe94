"""Where an image's pixels come from: a file on disk, or a message inside a ROS bag (core.formats.rosbag).

Image names stay strings (`Dive.image_path` joins them to images.folder), so every stage passes them to its workers
as before; only the read differs. A bag image's path is `<bag>/<topic>/<log time ns>.img`, which no file has.
"""

from __future__ import annotations

import os

import numpy as np


def in_bag(path: str | os.PathLike) -> bool:
    """True for an image name that points inside a ROS bag (and so is not a file)."""
    from core.formats.rosbag import IMAGE_SUFFIX, bag_image_ref

    return str(path).endswith(IMAGE_SUFFIX) and not os.path.isfile(path) and bag_image_ref(path) is not None


def image_exists(path: str | os.PathLike) -> bool:
    """A file that exists, or an image name inside a bag that exists (its message is checked when it is read)."""
    return os.path.isfile(path) or in_bag(path)


def read_bag_image(path: str | os.PathLike) -> np.ndarray:
    """The pixels of an image inside a bag, as cv2.imread(IMREAD_UNCHANGED) gives a file's (SensorDataError if
    they cannot be had)."""
    from core.formats.rosbag import read_bag_image as read

    return read(path)


def source_stat(path: str | os.PathLike) -> os.stat_result:
    """os.stat of the file that holds an image: the file itself, or for an image inside a bag the bag (a ROS 1
    .bag file, or a ROS 2 bag folder's metadata.yaml, which its writer finishes last): what a cache key hashes."""
    from core.formats.rosbag import bag_image_ref

    if not os.path.exists(path) and (ref := bag_image_ref(path)) is not None:
        bag = ref[0]
        return os.stat(bag / "metadata.yaml" if bag.is_dir() else bag)
    return os.stat(path)
