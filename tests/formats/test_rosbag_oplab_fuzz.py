"""Fuzzing the oplab and ROS bag readers as tests/formats/test_fuzz_readers.py fuzzes the ACFR ones: mutated and
corrupted files give a result or a SeafloorError naming the file, never a crash; what they read is sorted and
finite."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import SeafloorError
from tests.formats.test_fuzz_readers import MUTATIONS, PROFILE, mutate

FEW = settings(PROFILE, max_examples=max(10, PROFILE.max_examples // 10))
BAGS = settings(PROFILE, max_examples=max(8, PROFILE.max_examples // 12))  # each example reads a whole bag


@pytest.fixture(scope="module")
def oplab_dive(tmp_path_factory) -> Path:
    from tests.formats.test_oplab import _oplab_dive

    root = _oplab_dive(tmp_path_factory.mktemp("oplab") / "dive", image_records=True)
    from pipeline.inspect_dive import init_dive

    init_dive(root)
    return root


@pytest.fixture(scope="module")
def bag_dive(tmp_path_factory) -> Path:
    from tests.formats.test_rosbag import _spec, write_bag

    root = tmp_path_factory.mktemp("bag")
    write_bag(root / "dive", "mcap", n=9)
    write_bag(root / "dive.bag", "rosbag1", n=9)
    _spec(root, "dive")
    return root


def _sane(nav) -> None:
    for s in (nav.dvl.stamp_s, nav.depth.stamp_s, nav.attitude.stamp_s):
        assert np.all(np.isfinite(s)) and np.all(np.diff(s) > 0)
    assert np.all(np.isfinite(nav.depth.depth_m))


@pytest.mark.parametrize("which", ["nav/nav_standard.json", "mission.yaml"])
@FEW
@given(muts=MUTATIONS)
def test_mutated_oplab_files_fail_cleanly(oplab_dive, tmp_path_factory, which, muts):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav

    work = tmp_path_factory.mktemp("w")
    root = work / "dive"
    shutil.copytree(oplab_dive, root)
    path = root / which
    path.write_bytes(mutate(path.read_bytes(), muts))
    try:
        nav = load_nav(root, load_dive_spec(root / "dive.yaml"))
    except SeafloorError as e:
        assert Path(which).name in str(e) or "DVL" in str(e), f"error does not name {which}: {e}"
        return
    _sane(nav)


@pytest.mark.parametrize("bag", ["dive/dive.mcap", "dive.bag"])
@BAGS
@given(flips=st.lists(st.tuples(st.integers(0, 1 << 30), st.integers(1, 255)), min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.integers(0, 1 << 30)))
def test_corrupted_bags_fail_cleanly(bag_dive, tmp_path_factory, bag, flips, cut):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav

    work = tmp_path_factory.mktemp("w")
    shutil.copytree(bag_dive, work, dirs_exist_ok=True)
    path = work / bag
    data = bytearray(path.read_bytes())
    for at, x in flips:
        data[at % len(data)] ^= x
    if cut is not None:
        data = data[: cut % len(data)]
    path.write_bytes(bytes(data))
    text = (work / "dive.yaml").read_text()
    if bag.endswith(".bag"):
        (work / "dive.yaml").write_text(text.replace("files: [dive]", "files: [dive.bag]"))
    try:
        nav = load_nav(work, load_dive_spec(work / "dive.yaml"))
    except SeafloorError as e:
        assert "dive" in str(e), f"error does not name the bag: {e}"
        return
    _sane(nav)
