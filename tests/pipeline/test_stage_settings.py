"""Every stage's fingerprint holds exactly the settings it declares: a declared one changed makes it stale, any
other setting changed leaves it fresh. (The per-item tests, which run the stages, are in test_cache_*.py.)"""

from __future__ import annotations

import dataclasses

import pytest

from pipeline.config import flat_settings, load_config, settings_dict
from pipeline.dive import Dive
from pipeline.stages import HashCache, all_stages, fingerprint

STAGES = all_stages()


def _changed(cfg, dotted: str):
    """cfg with the numeric or boolean setting `dotted` changed."""

    def rebuild(node, parts):
        value = getattr(node, parts[0])
        if len(parts) > 1:
            return dataclasses.replace(node, **{parts[0]: rebuild(value, parts[1:])})
        if isinstance(value, bool):
            new = not value
        elif isinstance(value, (int, float)):
            new = type(value)(value * 2 + 1)
        else:
            raise TypeError(f"{dotted}: not numeric")
        return dataclasses.replace(node, **{parts[0]: new})

    return rebuild(cfg, dotted.split("."))


def _numeric(cfg) -> list[str]:
    return [k for k, v in flat_settings(cfg).items() if isinstance(v, (bool, int, float)) and not k.startswith("run.")]


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    root = tmp_path_factory.mktemp("dive")
    (root / "dive.yaml").write_text("origin: {latitude_deg: 0, longitude_deg: 0}\n")
    return Dive(root)


@pytest.mark.parametrize("stage", STAGES, ids=[s.name for s in STAGES])
def test_fingerprint_follows_exactly_the_declared_settings(stage, dive):
    cfg = load_config("default")
    bare = dataclasses.replace(stage, inputs=[])  # the settings alone: no raw or product input hashed
    cache = HashCache(dive.products / ".cache" / "hashes.json")
    base = fingerprint(dive, bare, cfg, cache)
    declared = set(settings_dict(cfg, stage.settings))
    numeric = _numeric(cfg)
    for key in [k for k in numeric if k in declared]:
        assert fingerprint(dive, bare, _changed(cfg, key), cache) != base, f"{stage.name}: {key} not in its key"
    for key in [k for k in numeric if k not in declared]:
        assert fingerprint(dive, bare, _changed(cfg, key), cache) == base, f"{stage.name}: {key} changes its key"


def test_every_setting_is_read_by_some_stage():
    """A setting no stage declares would change nothing, or (worse) change products without remaking them."""
    cfg = load_config("default")
    declared = set().union(*(settings_dict(cfg, s.settings) for s in STAGES))
    # stereo.calibration is read by `seafloor calibrate`, not by a stage of process
    orphans = sorted(k for k in flat_settings(cfg) if k not in declared and not k.startswith(("run.",
                                                                                              "stereo.calibration.")))
    assert not orphans, f"settings no stage declares: {orphans}"
