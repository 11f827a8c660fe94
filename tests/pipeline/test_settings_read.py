"""Every stage of `process` reads only the settings it declares (Stage.settings), and reads what it declares.

The tiny simulated dive runs through every stage, serially (no Dask client: ctx.map calls the functions in this
process), with each stage's `ctx.cfg` a recording copy of the config: every config dataclass is replaced by an
instance of a subclass made for its dotted place in the config (`stereo.features`), whose `__getattribute__` records
each field read by its dotted name (`stereo.features.n_features`). Being real instances of the config classes, the
copies pass isinstance checks and dataclasses.fields/asdict/replace, and compare and hash as the plain sections
(reading nothing); a section converted whole (asdict, to_dict, repr, pickling or copying) records every field in it.
A setting a stage reads that its fingerprint does not hold would leave its products stale when that setting
changes. The dive runs twice, the second time with the settings that choose the other code paths (OTHER_BRANCHES),
so that the settings only those read are checked too; a declared setting neither run reads is named, with why, in
NOT_EXERCISED or OVER_DECLARED. Reads of a config instance that is not the run's (a default `FeatureConfig()`, which
would ignore the run's setting) are an error too.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import Any

import pytest

SMALL = ["run.workers=1", "stereo.features.n_features=400", "stereo.loops.max_iterations=2",
         "stereo.bundle.max_iterations=3",
         "mesh.cell_size_m=1.0", "mesh.cell_margin_m=0.3", "mesh.voxel_size_m=0.025", "mesh.sdf_trunc_m=0.1",
         "mesh.texture_texel_m=0.01", "mesh.texture_image_scale=0.5", "mesh.view_max_candidates=4",
         "mesh.ortho_resolution_m=0.02", "mesh.bathymetry_resolution_m=0.1", "mesh.ortho_tile_px=128"]
"""Fewer features and iterations and coarse meshing, for a quick run; no setting chooses another code path."""
OTHER_BRANCHES = ["nav.solver=isam2", "nav.usbl_mode=descent_ascent", "stereo.bundle.neighbour_links=2",
                  "mesh.dense=true", "mesh.ortho_source=views", "stereo.bundle.window_pairs=20",
                  "stereo.bundle.overlap_pairs=5", "stereo.bundle.window_sweeps=2"]
"""The second run's: the code paths that read the settings the defaults leave unread (the iSAM2 solver, the USBL
fixes of the descent and ascent alone, bundle links beyond the visual odometry's, the bundle adjustment in
windows, the SGBM points of mesh.dense, the orthomosaic blended from the views)."""

_NO_GPS = "the tiny dive has no GPS fixes (it never surfaces)"
NOT_EXERCISED: dict[str, dict[str, str]] = {
    "check": {"nav.gps_sigma_m": _NO_GPS},
    "dead_reckoning": {"nav.gps_sigma_m": _NO_GPS},
    **{stage: {"nav.gps_sigma_m": _NO_GPS, "nav.gps_max_depth_m": _NO_GPS}
       for stage in ("slam_initial", "loop_closures", "bundle_adjust")},
    "habitat": {s: "the tiny dive has no labels" for s in ("habitat.cv_folds", "habitat.knn_k", "habitat.svm_c", "habitat.tree_max_depth")},
}
"""Declared settings that neither run on the tiny dive reads, by stage: {stage: {setting: why}}."""

OVER_DECLARED: dict[str, dict[str, str]] = {
    "slam_initial": {"nav.robust_max_iterations": "NavGraph.solve runs its robust re-solve only with loop closures "
                                                  "or a starting estimate, and slam_initial passes neither"},
}
"""Declared settings a stage reads on no dive (a needless rerun when they change, not a stale product): kept as
declared (they come with a shared list), named here so that the converse test stays exact."""


# --- the recording copy of the config ----------------------------------------------------------------------------

class Reads:
    """The dotted names of the settings read, for the stage now running; and the reads of config instances that
    are not the run's (a default FeatureConfig(), say: a setting the stage would then ignore)."""

    def __init__(self) -> None:
        self.by_stage: dict[str, set[str]] = {}
        self.foreign: dict[str, set[str]] = {}
        self.stage: str | None = None
        self.paused = 0
        self.known: dict[int, Any] = {}
        """The run's own plain config instances (those the runner and the fingerprint read), by id."""

    def add(self, name: str) -> None:
        if self.stage is not None and not self.paused:
            self.by_stage.setdefault(self.stage, set()).add(name)

    def add_foreign(self, obj: Any, name: str) -> None:
        if self.stage is not None and not self.paused and id(obj) not in self.known:
            self.foreign.setdefault(self.stage, set()).add(f"{type(obj).__name__}.{name}")

    def know(self, obj: Any) -> Any:
        self.known[id(obj)] = obj  # held, so that the id is not reused
        return obj


READS = Reads()


class _Paused:
    def __enter__(self) -> None:
        READS.paused += 1

    def __exit__(self, *exc) -> None:
        READS.paused -= 1


def _quiet() -> bool:
    """The read is dataclasses.replace copying a field it does not change into the new copy, which records its own
    reads in turn: not a use of the value."""
    code = sys._getframe(2).f_code
    return code.co_name == "replace" and code.co_filename == dataclasses.__file__


_CLASSES: dict[tuple[type, str], type] = {}


def _plain(obj: Any) -> Any:
    """The ordinary config dataclass that a recording copy stands for (nothing recorded)."""
    if not getattr(type(obj), "_recording_prefix", None):
        return obj
    base = type(obj).__mro__[1]
    values = {f.name: _plain(object.__getattribute__(obj, f.name)) for f in dataclasses.fields(base)}
    return READS.know(base(**values))


def _record_all(obj: Any, prefix: str) -> None:
    for f in dataclasses.fields(obj):
        value = object.__getattribute__(obj, f.name)
        if dataclasses.is_dataclass(value):
            _record_all(value, f"{prefix}.{f.name}")
        else:
            READS.add(f"{prefix}.{f.name}")


def _recording_class(base: type, prefix: str) -> type:
    """base's subclass whose instances record each field read as `prefix.field`."""
    key = (base, prefix)
    if key in _CLASSES:
        return _CLASSES[key]
    names = {f.name for f in dataclasses.fields(base)}

    def __getattribute__(self, name):
        value = object.__getattribute__(self, name)
        if name in names and not dataclasses.is_dataclass(value) and not _quiet():
            READS.add(f"{prefix}.{name}")
        return value

    def __reduce_ex__(self, protocol):
        # a pickled or copied section travels whole, where its reads are no longer seen
        _record_all(self, prefix)
        # as the plain section (pickle refuses the plain one's own reduction for an instance of another class)
        with _Paused():
            plain = _plain(self)
        base = type(plain)
        return functools.partial(base, **{f.name: object.__getattribute__(plain, f.name)
                                          for f in dataclasses.fields(base)}), ()

    def __repr__(self):
        _record_all(self, prefix)
        with _Paused():
            return repr(_plain(self))

    # as the plain section compares and hashes (a cache's key: the work behind the cache records its own reads)
    def __eq__(self, other):
        with _Paused():
            return _plain(self) == _plain(other)

    def __hash__(self):
        with _Paused():
            return hash(_plain(self))

    cls = type(f"Recording{base.__name__}", (base,), {
        "__getattribute__": __getattribute__, "__reduce_ex__": __reduce_ex__, "__repr__": __repr__,
        "__eq__": __eq__, "__hash__": __hash__, "_recording_prefix": prefix, "__module__": __name__})
    _CLASSES[key] = cls
    return cls


def recording(obj: Any, prefix: str = "") -> Any:
    """A copy of the config dataclass `obj` whose field reads are recorded (sub-dataclasses copied alike); the top
    level records nothing itself (its fields are the sections)."""
    values = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        values[f.name] = recording(value, f"{prefix}.{f.name}" if prefix else f.name) \
            if dataclasses.is_dataclass(value) else value
    if not prefix:
        return dataclasses.replace(obj, **values)
    return _recording_class(type(obj), prefix)(**values)


def _watch_plain_instances(cfg: Any, mp: pytest.MonkeyPatch) -> None:
    """Record reads of the config classes' plain instances other than the run's own (`cfg`'s sections)."""

    def walk(node: Any, top: bool) -> None:
        if not top:
            READS.know(node)
            cls = type(node)
            if "__getattribute__" not in cls.__dict__:
                names = {f.name for f in dataclasses.fields(cls)}

                def __getattribute__(self, name, names=names):
                    value = object.__getattribute__(self, name)
                    if name in names:
                        READS.add_foreign(self, name)
                    return value

                mp.setattr(cls, "__getattribute__", __getattribute__)
        for f in dataclasses.fields(node):
            value = object.__getattribute__(node, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, False)

    walk(cfg, True)


# --- the run --------------------------------------------------------------------------------------------------

def _recording_context(real_context: type) -> type:
    """pipeline.stages.Context, with `cfg` the recording copy and the stage's reads recorded under its name."""
    from pipeline.config import settings_dict

    @dataclasses.dataclass
    class RecordingContext(real_context):
        def __post_init__(self) -> None:
            self.real_cfg = self.cfg
            self.cfg = recording(self.cfg)
            READS.stage = self.stage

        @property
        def settings(self) -> dict[str, Any]:
            # what its fingerprint holds, by the real config; a value looked up counts as read
            with _Paused():
                return _RecordingDict(settings_dict(self.real_cfg, self.settings_read))

        def item_settings(self, *patterns: str) -> dict[str, Any]:
            # every setting of an item's key is read: it changes the item
            plain = real_context(dive=self.dive, cfg=self.real_cfg, stage=self.stage, settings_read=self.settings_read)
            with _Paused():
                out = plain.item_settings(*patterns)
            for name in out:
                READS.add(name)
            return out

    return RecordingContext


class _RecordingDict(dict):
    def __getitem__(self, key):
        READS.add(key)
        return super().__getitem__(key)

    def get(self, key, default=None):
        READS.add(key)
        return super().get(key, default)


@pytest.fixture(scope="module")
def run(tiny_dive, tmp_path_factory):
    """(stages, the config, settings read by stage, foreign reads by stage) of every stage of `process` on the tiny
    dive, run with SMALL and then again with OTHER_BRANCHES (the stages those make stale, and the always-run ones)."""
    import pipeline.stages as stages_module
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import all_stages, run_stages

    dive = Dive(tiny_dive, tmp_path_factory.mktemp("settings_read") / "products")
    stages = all_stages()
    mp = pytest.MonkeyPatch()
    context = _recording_context(stages_module.Context)
    mp.setattr(stages_module, "Context", context)
    try:
        for overrides in (SMALL, SMALL + OTHER_BRANCHES):
            cfg = load_config("default", dive.root, overrides)
            _watch_plain_instances(cfg, mp)
            run_stages(dive, cfg, stages, client=None)
            # the prepare steps run only beside a cluster; what they read to plan their items is the stage's
            for s in [s for s in stages if s.prepare is not None]:
                s.prepare(context(dive=dive, cfg=cfg, stage=s.name, settings_read=s.settings))
    finally:
        mp.undo()
        READS.stage = None
    return stages, cfg, READS.by_stage, READS.foreign


def _declared(cfg, stage) -> set[str]:
    from pipeline.config import settings_dict

    return set(settings_dict(cfg, stage.settings))


def _covered(name: str, declared: set[str]) -> bool:
    """A read names a setting, or a whole dict-valued one whose entries are the settings."""
    return name in declared or any(d.startswith(name + ".") for d in declared)


def test_every_stage_reads_only_the_settings_it_declares(run):
    stages, cfg, reads, _ = run
    undeclared = {s.name: sorted(n for n in reads.get(s.name, ()) if not _covered(n, _declared(cfg, s)))
                  for s in stages}
    undeclared = {k: v for k, v in undeclared.items() if v}
    assert not undeclared, f"settings read but not declared (not in the stage's fingerprint): {undeclared}"


def test_every_declared_setting_is_read_or_said_why_not(run):
    from pipeline.config import settings_dict

    stages, cfg, reads, _ = run
    unread = {}
    for s in stages:
        got = reads.get(s.name, set())
        excused = {**NOT_EXERCISED.get(s.name, {}), **OVER_DECLARED.get(s.name, {})}
        for pat in s.settings:
            names = set(settings_dict(cfg, [pat]))
            if pat in excused or names <= set(excused) or any(_covered(r, names) for r in got):
                continue
            unread.setdefault(s.name, []).append(pat)
    assert not unread, f"declared settings the run never read (and not in NOT_EXERCISED): {unread}"
    stale = {f"{stage}: {name}" for table in (NOT_EXERCISED, OVER_DECLARED) for stage, names in table.items()
             for name in names if name in reads.get(stage, ()) or name not in _declared(cfg, _named(stages, stage))}
    assert not stale, f"excuses for settings that were read, or that the stage does not declare: {sorted(stale)}"


def _named(stages, name: str):
    return next(s for s in stages if s.name == name)


def test_the_recording_copy_sees_what_library_code_does_with_a_section():
    import copy
    import pickle

    import numpy as np

    from core.dataclass_yaml import to_dict
    from pipeline.config import load_config
    from stereo.config import FeatureConfig, StereoConfig

    real = load_config("default")
    cfg = recording(real)

    def reads(fn) -> set[str]:
        READS.stage = "-"
        try:
            fn()
            return READS.by_stage.pop("-", set())
        finally:
            READS.stage = None

    st = cfg.stereo
    assert isinstance(st, StereoConfig) and isinstance(st.features, FeatureConfig)
    assert reads(lambda: st.features.n_features) == {"stereo.features.n_features"}
    assert reads(lambda: st.features) == set()  # a subsection is not a setting; its fields are
    # replace copies the fields it keeps without reading them; the copy records its own reads
    assert reads(lambda: dataclasses.replace(st.features, n_features=3).bucket_px) == {"stereo.features.bucket_px"}
    assert dataclasses.replace(st.features, n_features=3) == dataclasses.replace(real.stereo.features, n_features=3)
    everything = {f"stereo.features.{f.name}" for f in dataclasses.fields(FeatureConfig)}
    assert reads(lambda: dataclasses.asdict(st.features)) == everything
    assert reads(lambda: to_dict(st.features)) == everything
    assert reads(lambda: repr(st.features)) == everything
    assert reads(lambda: pickle.loads(pickle.dumps(st.features))) == everything
    assert reads(lambda: copy.deepcopy(st.features)) == everything
    assert pickle.loads(pickle.dumps(st.features)) == real.stereo.features
    # compared and hashed as the plain section, reading nothing (a cache's key)
    assert reads(lambda: (hash(st), st == real.stereo, {st: 1}[real.stereo])) == set()
    assert hash(st) == hash(real.stereo) and st == real.stereo and real.stereo == st
    assert [f.name for f in dataclasses.fields(st.features)] == [f.name for f in dataclasses.fields(FeatureConfig)]
    assert reads(lambda: np.asarray(cfg.mesh.lod_face_fractions)) == {"mesh.lod_face_fractions"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.features.n_features = 3

    # a default instance read during a stage is seen; the run's own plain config is not
    with pytest.MonkeyPatch.context() as mp:
        _watch_plain_instances(real, mp)
        READS.stage = "-"
        try:
            _ = FeatureConfig().n_features, real.stereo.features.bucket_px, st.features.clahe_clip
        finally:
            READS.stage = None
    assert READS.foreign.pop("-") == {"FeatureConfig.n_features"}
    assert READS.by_stage.pop("-") == {"stereo.features.clahe_clip"}


def test_no_stage_reads_a_config_other_than_the_runs(run):
    """A stage (or a function it calls without its section) that reads a default config ignores the run's setting."""
    _, _, _, foreign = run
    foreign = {k: sorted(v) for k, v in foreign.items()}
    assert not foreign, f"reads of config instances that are not the run's: {foreign}"

