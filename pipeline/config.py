"""The processing configuration: one typed section per package, layered from presets, the dive and `--set`.

Layers (later wins): code defaults < `configs/<preset>.yaml` < `<dive>/config.yaml` < `--set section.key=value`.
Unknown keys are an error with a "did you mean" (OpenSfM and hloc would silently ignore them).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from collections.abc import Sequence
from typing import Any

from core.dataclass_yaml import from_dict, merge, parse_set, to_dict
from core.errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

# section name -> (module, class); each package owns its section.
SECTIONS = {
    "nav": ("navigation.config", "NavConfig"),
    "stereo": ("stereo.config", "StereoConfig"),
    "mesh": ("meshing.config", "MeshConfig"),
    "habitat": ("habitat.config", "HabitatConfig"),
    "mosaic": ("mosaic.config", "MosaicConfig"),
}


@dataclass(frozen=True)
class RunConfig:
    workers: int = 0
    """Dask worker processes for per-pair and per-cell work; 0 = one per core, 1 = serial in this process."""
    scheduler: str = ""
    """Address of an existing Dask scheduler (tcp://HOST:PORT); empty = start a local cluster."""
    memory_limit_per_worker: str = "auto"
    """Dask worker memory limit (e.g. 4GB); auto shares the machine's memory between workers."""


@lru_cache(maxsize=1)
def config_class() -> type:
    """The top-level Config dataclass, built from the sections whose packages are installed."""
    fields: list[tuple[str, type, Any]] = [("run", RunConfig, field(default_factory=RunConfig))]
    for name, (module, cls_name) in SECTIONS.items():
        try:
            cls = getattr(importlib.import_module(module), cls_name)
        except (ImportError, AttributeError):
            continue
        fields.append((name, cls, field(default_factory=cls)))
    return dataclasses.make_dataclass("Config", fields, frozen=True)


def _read_yaml(path: Path) -> dict:
    from core.formats.textio import load_yaml, read_text

    data = load_yaml(read_text(path, ConfigError, "config file"), path, ConfigError) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections")
    return data


def preset_names() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load_config(preset: str | None = "default", dive_root: str | os.PathLike | None = None,
                overrides: list[str] | None = None) -> Any:
    """Build the Config from its layers; every layer is validated on its own so errors name their source."""
    cls = config_class()
    layers: list[tuple[str, dict]] = []
    if preset:
        path = CONFIG_DIR / f"{preset}.yaml"
        if not path.exists():
            raise ConfigError(f"preset {preset!r} not found; available: {', '.join(preset_names())}")
        layers.append((str(path), _read_yaml(path)))
    if dive_root is not None and (Path(dive_root) / "config.yaml").exists():
        path = Path(dive_root) / "config.yaml"
        layers.append((str(path), _read_yaml(path)))
    layers.append(("--set", parse_set(overrides)))
    merged: dict = {}
    for source, data in layers:
        try:
            from_dict(cls, data)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
        merged = merge(merged, data)
    return from_dict(cls, merged)


def flat_settings(cfg: Any) -> dict[str, Any]:
    """Every setting of `cfg` by its dotted name (`stereo.features.n_features`), as `--set` spells it."""
    out: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = node

    walk("", to_dict(cfg))
    return out


def settings_dict(cfg: Any, patterns: Sequence[str]) -> dict[str, Any]:
    """The settings a stage reads, by dotted name: those that `patterns` name.

    A pattern names a section (`nav`), a subsection (`stereo.features`), one setting (`mesh.voxel_size_m`) or a
    glob over dotted names (`mesh.pair_*`). A pattern that names no setting is an error: a stage would then be keyed
    by less than it reads, and a renamed setting would silently leave its products stale.
    """
    import fnmatch

    flat = flat_settings(cfg)
    out: dict[str, Any] = {}
    for pat in patterns:
        hits = {k: v for k, v in flat.items() if k == pat or k.startswith(pat + ".") or fnmatch.fnmatchcase(k, pat)}
        if not hits:
            raise ConfigError(f"settings pattern {pat!r} names no setting")
        out.update(hits)
    return dict(sorted(out.items()))
