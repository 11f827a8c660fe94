from __future__ import annotations

from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


@pytest.fixture
def stereo_data():
    """stereo_data("name") -> the folder of a real data set, or skip the test with a clear message."""

    def get(name: str) -> Path:
        d = DATA / name
        if not d.is_dir():
            pytest.skip(f"real test data {d} not found (expected the shared data folder beside the repo)")
        return d

    return get
