"""Shared fixtures. Real data lives in ../shared/data beside the checkout; tests that need it skip without it."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def tiny_dive(tmp_path_factory) -> Path:
    """The `tiny` simulated dive (about 40 pairs at 340x256), generated once per test session. Do not write into it
    except under products folders you name yourself (`--out`)."""
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("tiny") / "dive"
    rc = main(["-q", "simulate", "--preset", "tiny", "--seed", "3", str(out)])
    assert rc == 0, "seafloor simulate --preset tiny failed"
    return out
