"""The stage framework: an explicit ordered list of small functions over a Dive, each skipped when fresh.

A stage declares the products it reads and writes (by their names in `pipeline.dive.LAYOUT`) and the settings it
reads (`settings`: sections, subsections, single settings or globs of dotted names). It is fresh when its report
records the same fingerprint (those settings, the seafloor version and the content of its declared inputs) and all
its declared outputs exist. Per-item work goes through `Context.map`, which runs on Dask when a client is present and
serially otherwise; each item's product carries a key (`item_key`) of exactly what made it (the item, the settings
that change it and its input files), so an interrupted stage resumes where it stopped and a changed setting remakes
only the items it changes.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import resource
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from core.atomic import atomic_write_text
from pipeline.config import settings_dict
from pipeline.dive import Dive
from core.errors import ConfigError, StageError
from pipeline.logs import SummarySeen

logger = logging.getLogger(__name__)

VERSION = "0.1.0"
PREPARE_PRIORITY = -10
"""Dask priority of prepare steps: below every stage's own tasks (priority 0), so they only take idle cores."""
# a shared argument above this size goes to the workers once (Context._shared), not in every task
SCATTER_BYTES = 16_000

# Modules that contribute stages. Each defines STAGES = [Stage(name, fn, inputs, outputs, settings, ...)].
STAGE_MODULES = ["pipeline.stages_check", "pipeline.stages_nav", "pipeline.stages_stereo", "pipeline.stages_mesh",
                 "pipeline.stages_habitat", "pipeline.stages_mosaic", "pipeline.stages_evaluate",
                 "pipeline.stages_viewer", "pipeline.stages_report"]
# The pipeline order; a stage not named here runs after the named ones of its module.
ORDER = ["check", "mosaic", "dead_reckoning", "slam_initial", "stereo_pairs", "colour_model", "loop_closures",
         "bundle_adjust", "habitat", "pair_meshes", "fuse", "texture", "lod", "ortho", "evaluate", "viewer",
         "report"]


@dataclass
class Stage:
    name: str
    fn: Callable[["Context"], dict]
    inputs: Sequence[str] = ()
    """Products it reads, by name (pipeline.dive.LAYOUT), or raw paths prefixed with 'raw:' ('raw:*' = every raw
    input that dive.yaml names); folders are hashed whole. A name ending in '?' is read when it exists (hashed as
    present or missing) and is not required. 'file:<setting>' is the file that a setting names (relative to the dive
    folder, or absolute; none when the setting is empty), such as habitat.labels_csv."""
    outputs: Sequence[str] = ()
    """Products it writes, by name; one it cannot make for a dive is named, with why, in its result's "not_made"."""
    settings: Sequence[str] = ()
    """The settings it reads (config.settings_dict patterns): they, and nothing else, enter its fingerprint."""
    always: bool = False
    """Run every time (the report, which summarises the latest run)."""
    prepare: Callable[["Context"], list] | None = None
    """Work of this stage that needs only `prepare_inputs`: on a cluster, once the stages that make those inputs
    are done, the runner calls it as the next stage queues its own tasks, and it returns futures
    (Context.submit_map) that run at low priority on the cores that the stages in between leave idle. The stage
    itself waits for them (Context.wait_prepared) and must not depend on them: it redoes whatever they did not
    finish."""
    prepare_inputs: Sequence[str] = ()
    prepare_after: str | None = None
    """A stage of the run that the prepare step waits for besides its inputs' makers: one whose serial work in the
    driver it would slow down by taking the cores that stage leaves idle only now and then."""

    def __post_init__(self) -> None:
        if isinstance(self.settings, str):
            self.settings = [self.settings]
        self.settings = list(self.settings or ())


@dataclass(frozen=True)
class ItemFailure:
    """What `Context.map(..., name=...)` gives for an item whose task raised: the stage goes on without it."""

    item: str
    reason: str


@dataclass
class Context:
    dive: Dive
    cfg: Any
    force: bool = False
    client: Any = None
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("seafloor.stage"))
    stage: str = ""
    settings_read: Sequence[str] = ()
    """The stage's declared settings (Stage.settings)."""
    prepared: list | None = None
    """The futures of this stage's prepare step, None when it had none (serial runs)."""
    failures: list = field(default_factory=list)
    """{"item", "reason"} of every item that failed in this stage's maps (they enter its report as "failed")."""
    deferred: list = field(default_factory=list)
    """Later stages' prepare steps to start once this stage has queued its own tasks (its first map), so that
    theirs wait behind this stage's at their lower priority instead of taking the cores that are idle at its start."""

    @property
    def settings(self) -> dict[str, Any]:
        """The values of the settings this stage declares, by dotted name (what its fingerprint holds)."""
        return settings_dict(self.cfg, self.settings_read)

    def item_settings(self, *patterns: str) -> dict[str, Any]:
        """The settings that change one item's product, by dotted name, for its `item_key`: each pattern must lie
        within the stage's declared settings (a per-item key holds no more than the stage reads)."""
        declared = self.settings
        out = settings_dict(self.cfg, patterns)
        extra = sorted(set(out) - set(declared))
        if extra:
            raise StageError(f"{self.stage}: per-item settings {extra} are not among the stage's declared settings")
        return out

    def start_deferred(self) -> None:
        while self.deferred:
            self.deferred.pop(0)()

    def _shared(self, args: Sequence) -> list:
        """Shared arguments, the big ones scattered to every worker once instead of pickled into every task (a
        list of 26,000 file names in each of 50,000 tasks is 100 GB on the scheduler and the workers).

        Each is scattered whole, as one future: scattering a list or dict itself would make a future per element.
        Under a key of its own (hash=False): scatter names data by its hash, so the next map's scatter of the same
        list (every map of a stage shares the pair files) would reuse the key that the last map's future releases,
        and the release, which travels behind the new scatter, makes the scheduler forget the data its new tasks
        need ("lost dependencies")."""
        return [self.client.scatter([a], broadcast=True, hash=False)[0] if _is_big(a) else a for a in args]

    def submit_map(self, fn: Callable, items: Sequence, *args: Any, priority: int = PREPARE_PRIORITY) -> list:
        """Futures of fn(item, *args) on the cluster, not waited for (a stage's prepare step); [] when serial."""
        if self.client is None or not items:
            return []
        shared = self._shared(args)
        return self.client.map(fn, list(items), *[[a] * len(items) for a in shared], pure=False, priority=priority)

    def wait_prepared(self) -> list:
        """Wait for the prepare step's futures; returns those that finished without error (a failed one is only
        logged: the stage does that item's work itself)."""
        if not self.prepared:
            return []
        from dask.distributed import wait

        wait(self.prepared)
        done = [f for f in self.prepared if f.status == "finished"]
        for f in [f for f in self.prepared if f.status != "finished"][:3]:
            self.log.warning("%s: a prepared item failed (%s); the stage redoes it", self.stage, f.exception())
        self.prepared = []
        return done

    def map(self, fn: Callable, items: Sequence, *args: Any, desc: str | None = None, unit: str = "item",
            costs: Sequence[float] | None = None, name: Callable[[Any], str] | None = None) -> list:
        """[fn(item, *args) for item in items], on the Dask cluster when there is one, with a progress bar.

        costs: the items' relative costs, where they differ much: the cluster starts the costliest first (the
        longest-processing-time rule), so that no long item is left to the end to run on one core while the others
        idle. Dask otherwise starts them in the order given.
        name: an item's name ("cell 3_4"), for maps whose items may fail alone: the result of an item whose
        task raised (or whose worker died) is then an ItemFailure, recorded in `failures`, instead of the error
        ending the stage."""
        return list(self.imap(fn, items, *args, desc=desc, unit=unit, costs=costs, name=name))

    def _failed(self, item: Any, name: Callable[[Any], str], e: BaseException) -> ItemFailure:
        f = ItemFailure(name(item), f"{type(e).__name__}: {str(e).strip()[:300]}")
        self.log.warning("%s: %s failed and is left out: %s", self.stage, f.item, f.reason)
        self.log.debug("%s: %s failed", self.stage, f.item, exc_info=e)
        self.failures.append({"item": f.item, "reason": f.reason})
        return f

    def imap(self, fn: Callable, items: Sequence, *args: Any, desc: str | None = None, unit: str = "item",
             costs: Sequence[float] | None = None, name: Callable[[Any], str] | None = None) -> Iterator:
        """`map` as a generator: each result as soon as it and all those before it are done, so that the driver
        can consume them (stitch cells into one file, say) while the cluster works on the rest."""
        from tqdm import tqdm

        items = list(items)
        if costs is not None and len(costs) != len(items):
            raise ValueError(f"map: {len(costs)} costs for {len(items)} items")
        if not items:
            return
        bar = tqdm(total=len(items), desc=desc or self.stage, unit=unit, leave=False, dynamic_ncols=True,
                   disable=None)
        try:
            if self.client is None:
                from threadpoolctl import threadpool_limits

                for it in items:
                    # one BLAS thread, as on a worker: a threaded BLAS splits long dot products differently, and
                    # the serial run's figures would differ from a cluster's in the last digit
                    with threadpool_limits(1, user_api="blas"):
                        if name is None:
                            out = fn(it, *args)
                        else:
                            try:
                                out = fn(it, *args)
                            except Exception as e:  # noqa: BLE001 - one bad item never stops a dive
                                out = self._failed(it, name, e)
                    bar.update(1)
                    yield out
                return
            from dask.distributed import as_completed

            shared = self._shared(args)
            if costs is None:
                futures = self.client.map(fn, items, *[[a] * len(items) for a in shared], pure=False)
            else:
                # submitted costliest first, at priorities len(items)..1 (all above the prepare steps'), so that
                # neither an idle worker nor the scheduler's queue starts a cheap one before
                futures = [None] * len(items)
                by_cost = sorted(range(len(items)), key=lambda k: -float(costs[k]))
                for r, k in enumerate(by_cost):
                    futures[k] = self.client.submit(fn, items[k], *shared, pure=False, priority=len(items) - r)
            self.start_deferred()
            index = {f.key: k for k, f in enumerate(futures)}
            results: dict[int, Any] = {}
            nxt = 0
            for fut in as_completed(futures):
                k = index[fut.key]
                if name is None:
                    results[k] = fut.result()
                else:
                    try:
                        results[k] = fut.result()
                    except Exception as e:  # noqa: BLE001 - a raising task or a worker killed too often
                        results[k] = self._failed(items[k], name, e)
                futures[k] = fut = None  # the last reference: the worker may drop its copy of the result
                bar.update(1)
                while nxt in results:
                    yield results.pop(nxt)
                    nxt += 1
        finally:
            bar.close()


def item_key(item: Any, *extra: Any, inputs: Sequence[str | Path] = ()) -> str:
    """A fingerprint of one item's product: its description, the settings and arrays that change it (`extra`), and
    the (size, mtime) of its input files."""
    import numpy as np

    h = hashlib.sha256(VERSION.encode())
    h.update(json.dumps(item, sort_keys=True, default=str).encode())
    for e in extra:
        if isinstance(e, np.ndarray):
            h.update(e.tobytes())
        elif isinstance(e, dict):
            h.update(json.dumps(e, sort_keys=True, default=str).encode())
        else:
            h.update(repr(e).encode())
    from core.image_source import source_stat

    for p in inputs:
        st = source_stat(p)  # an image inside a ROS bag: the bag's
        h.update(f"{p}|{st.st_size}|{st.st_mtime_ns}".encode())
    return h.hexdigest()


def _key_path(out: Path) -> Path:
    return Path(str(out) + ".key")


def item_done(outs: Sequence[Path], key: str) -> bool:
    """The item's outputs exist and were made from the same inputs and settings (`<first output>.key`)."""
    k = _key_path(Path(outs[0]))
    return all(Path(o).exists() for o in outs) and k.exists() and k.read_text() == key


def mark_item_done(outs: Sequence[Path], key: str) -> None:
    """Record the key of a finished item, after its outputs were written (atomically: a crash leaves no key)."""
    atomic_write_text(_key_path(Path(outs[0])), key)


def forget_items(ctx: "Context", paths: Iterable[Path]) -> None:
    """With --force, drop the item keys so that every item is recomputed."""
    if ctx.force:
        for p in paths:
            _key_path(Path(p)).unlink(missing_ok=True)


def reason_counts(reasons: Iterable[str]) -> dict[str, int]:
    """How many items were skipped or failed for each kind of reason (its words before any detail), most first."""
    counts: dict[str, int] = {}
    for r in reasons:
        key = str(r).split(":")[0].split("(")[0].strip()
        counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def _is_big(a: Any) -> bool:
    return _nbytes(a) > SCATTER_BYTES


def _nbytes(a: Any) -> int:
    """An argument's size in a task: arrays by their bytes, anything else by its pickled size (sys.getsizeof of a
    list counts only its pointers, not the strings in it)."""
    import pickle

    import numpy as np

    if isinstance(a, np.ndarray):
        return a.nbytes
    if isinstance(a, dict):
        return sum(_nbytes(v) for v in a.values())
    try:
        return len(pickle.dumps(a, protocol=pickle.HIGHEST_PROTOCOL))
    except Exception:  # noqa: BLE001 - what pickle cannot take, Dask's own serialisation may: not scattered
        return 0


def _load_module_stages(module_name: str) -> list[Stage]:
    module = importlib.import_module(module_name)
    return [Stage(*row) if not isinstance(row, Stage) else row for row in getattr(module, "STAGES", [])]


def all_stages() -> list[Stage]:
    stages: list[Stage] = []
    for module_name in STAGE_MODULES:
        stages.extend(_load_module_stages(module_name))
    position = {name: k for k, name in enumerate(ORDER)}
    # Stable sort: named stages by ORDER, others keep their place after the named stage before them.
    keyed, last = [], -1.0
    for k, s in enumerate(stages):
        last = position.get(s.name, last + 1e-3)
        keyed.append((last, k, s))
    stages = [s for _, _, s in sorted(keyed, key=lambda t: (t[0], t[1]))]
    names = [s.name for s in stages]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise StageError(f"duplicate stage names: {sorted(dupes)}")
    return stages


def select(stages: list[Stage], start: str | None, stop: str | None) -> list[Stage]:
    names = [s.name for s in stages]
    for n in (start, stop):
        if n and n not in names:
            import difflib

            close = difflib.get_close_matches(n, names, n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ConfigError(f"no stage named {n!r}{hint} (stages: {', '.join(names)})")
    i = names.index(start) if start else 0
    j = names.index(stop) + 1 if stop else len(names)
    if i >= j:
        raise ConfigError(f"--from {start} comes after --to {stop}")
    return stages[i:j]


# --- fingerprints -------------------------------------------------------------------------------------------

class HashCache:
    """Content hashes of product files, memoised on (size, mtime_ns) so unchanged files are not re-read."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.data: dict[str, list] = json.loads(path.read_text()) if path.exists() else {}
        except json.JSONDecodeError:
            self.data = {}
        self.dirty = False

    def file_hash(self, p: Path) -> str:
        st = p.stat()
        key = str(p)
        hit = self.data.get(key)
        if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        digest = h.hexdigest()
        self.data[key] = [st.st_size, st.st_mtime_ns, digest]
        self.dirty = True
        return digest

    def save(self) -> None:
        if self.dirty:
            atomic_write_text(self.path, json.dumps(self.data))
            self.dirty = False


def _paths_under(p: Path) -> Iterable[Path]:
    """The files of a folder input (not hidden ones, nor the per-item keys beside its products: the products'
    content is what a later stage reads), or the file itself."""
    if p.is_dir():
        for q in sorted(p.rglob("*")):
            if q.is_file() and not q.name.startswith(".") and not q.name.endswith(".key"):
                yield q
    elif p.exists():
        yield p


def fingerprint(dive: Dive, stage: Stage, cfg: Any, cache: HashCache) -> str:
    h = hashlib.sha256()
    h.update(f"{VERSION}|{stage.name}".encode())
    h.update(json.dumps(settings_dict(cfg, stage.settings), sort_keys=True, default=str).encode())
    for rel in (r.rstrip("?") for r in stage.inputs):
        if rel.startswith("file:"):
            named = str(settings_dict(cfg, [rel[5:]])[rel[5:]] or "")
            q = dive.raw(named) if named else None  # an absolute setting stays absolute (Path / absolute)
            if q is not None and q.is_file():
                st = q.stat()
                h.update(f"{rel}|{q}|{st.st_size}|{st.st_mtime_ns}".encode())
            else:
                h.update(f"{rel}|{named}|missing".encode())
        elif rel.startswith("raw:"):
            # Raw inputs are read-only and large (images): size and mtime identify them.
            bases = dive.raw_inputs() if rel == "raw:*" else [dive.raw(rel[4:])]
            for q in (q for base in bases for q in _paths_under(base)):
                st = q.stat()
                h.update(f"{q.relative_to(dive.root)}|{st.st_size}|{st.st_mtime_ns}".encode())
        else:
            base = dive.path(rel, make_parent=False)
            if not base.exists():
                h.update(f"{rel}|missing".encode())
            for q in _paths_under(base):
                h.update(f"{q.relative_to(dive.products)}|{cache.file_hash(q)}".encode())
    return h.hexdigest()


def is_fresh(dive: Dive, stage: Stage, fp: str) -> bool:
    report = dive.load_report(stage.name)
    if not report or report.get("fingerprint") != fp or report.get("status") != "done":
        return False
    not_made = (report.get("result") or {}).get("not_made") or {}
    return all(dive.path(o, make_parent=False).exists() or o in not_made for o in stage.outputs)


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (a stage's, or one of its tasks')."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _release_memory() -> float:
    """Collect garbage and hand freed heap back to the OS; returns the RSS after, MB.

    glibc keeps freed heap mapped: without this the driver held the bundle adjustment's heap (4.2 GB on the
    survey preset) through every later stage, beside the workers doing the meshing."""
    import ctypes
    import gc

    import psutil

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass
    return psutil.Process().memory_info().rss / 1e6


def run_stages(dive: Dive, cfg: Any, stages: list[Stage], *, force: bool = False, client: Any = None) -> list[dict]:
    """Run `stages` in order, skipping fresh ones; returns one summary dict per stage.

    A stage that raises does not end the job (except `check`, whose errors say the input cannot be used): its
    report says why it failed, the stages that need one of its products are left out (their reports say which),
    and every other stage runs. The job then raises StageError naming the stages that failed."""
    cache = HashCache(dive.cache_dir / "hashes.json")
    lost: dict[str, str] = {}  # product -> the stage that failed (or was left out) and so did not make it
    failed: dict[str, dict[str, str]] = {"failed": {}, "blocked": {}}  # status -> {stage: why}
    summaries = []
    made_by = {o: s.name for s in stages for o in s.outputs}
    to_prepare = {s.name: s for s in stages if s.prepare is not None and client is not None}
    prepared: dict[str, list] = {}
    finished: set[str] = set()
    names = {s.name for s in stages}

    def ready_prepares() -> list[Stage]:
        out = []
        for name, s in list(to_prepare.items()):
            if name in finished:
                del to_prepare[name]
                continue
            # its inputs are made: by a stage of this run that is done, or before this run
            if all(made_by.get(r) in finished | {None} for r in s.prepare_inputs) \
                    and all(dive.path(r, make_parent=False).exists() for r in s.prepare_inputs) \
                    and (s.prepare_after in finished or s.prepare_after not in names):
                del to_prepare[name]
                out.append(s)
        return out

    def launch(s: Stage) -> None:
        pctx = Context(dive=dive, cfg=cfg, force=force, client=client, log=logging.getLogger(f"seafloor.{s.name}"),
                       stage=s.name, settings_read=s.settings)
        try:
            prepared[s.name] = s.prepare(pctx)
        except Exception as e:  # an optimisation only: the stage does the work itself
            logger.warning("%s: could not start its work ahead (%s)", s.name, e)
            return
        logger.debug("%s: %d items started ahead", s.name, len(prepared[s.name]))

    # Ready prepare steps start with the next stage that runs, after it queued its own tasks (Context.deferred);
    # one for that stage itself starts before it. Those of stages that turn out fresh are never started.
    deferred = ready_prepares()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="fingerprint") as hasher:
        for stage in stages:
            report = dive.load_report(stage.name)
            runs_anyway = force or stage.always or not report or report.get("status") != "done"
            fp = None if runs_anyway else fingerprint(dive, stage, cfg, cache)
            if fp is not None and is_fresh(dive, stage, fp):
                logger.info("%s: up to date, skipping (use --force to redo)", stage.name)
                summaries.append({"stage": stage.name, "skipped": True})
                prepared.pop(stage.name, None)
                deferred = [s for s in deferred if s.name != stage.name]
                finished.add(stage.name)
                deferred += ready_prepares()
                continue
            needs = [rel for rel in stage.inputs if rel in lost]
            if needs:
                why = f"left out: it needs {needs[0]}, which {lost[needs[0]]} did not make"
                _record_failure(dive, stage, "blocked", why, lost, failed)
                summaries.append({"stage": stage.name, "skipped": True, "blocked": why})
                deferred = [s for s in deferred if s.name != stage.name]
                continue
            try:
                deferred = _run_one(dive, cfg, stage, force, client, cache, hasher, fp, summaries, launch, deferred,
                                    prepared)
            except Exception as e:  # noqa: BLE001 - one failed stage never stops the dive; check's does
                if stage.name == "check":
                    raise
                why = f"{type(e).__name__}: {str(e).strip()}"
                logger.error("%s failed: %s (the stages that need its products are left out; the others go on)",
                             stage.name, why)
                logger.debug("%s failed", stage.name, exc_info=e)
                _record_failure(dive, stage, "failed", why, lost, failed)
                summaries.append({"stage": stage.name, "skipped": False, "failed": why})
                deferred = []
                continue
            finished.add(stage.name)
            deferred += ready_prepares()
    cache.save()
    if failed["failed"]:
        raised, left = failed["failed"], list(failed["blocked"])
        raise StageError(f"{len(raised)} stage{'s' if len(raised) > 1 else ''} failed: "
                         + "; ".join(f"{k}: {v}" for k, v in raised.items())  # whole: the end says what to do
                         + (f"; left out for want of their products: {', '.join(left)}" if left else "")
                         + f". Every other product was made; the reports are in {dive.reports_dir}")
    return summaries


def _record_failure(dive: Dive, stage: Stage, status: str, why: str, lost: dict[str, str],
                    failed: dict[str, dict[str, str]]) -> None:
    failed[status][stage.name] = why
    for o in stage.outputs:
        lost.setdefault(o, stage.name)
    dive.save_report(stage.name, {"stage": stage.name, "status": status, "version": VERSION, "error": why,
                                  "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})


def _run_one(dive: Dive, cfg: Any, stage: Stage, force: bool, client: Any, cache: "HashCache", hasher,
             fp: str | None, summaries: list, launch: Callable, deferred: list, prepared: dict) -> list:
    """Run one stage that is not fresh and save its report; returns the prepare steps deferred to the next."""
    for s in [s for s in deferred if s.name == stage.name]:
        launch(s)
    deferred = [s for s in deferred if s.name != stage.name]
    for rel in stage.inputs:
        if rel.startswith(("raw:", "file:")) or rel.endswith("?"):
            continue
        if not dive.path(rel, make_parent=False).exists():
            raise StageError(f"{stage.name}: input {dive.path(rel, make_parent=False)} is missing "
                             f"(run the stage that makes it first, or drop --from)")
    # A stage that runs anyway has its inputs hashed as it starts, in a thread (hashlib and file reads release
    # the GIL), not before it: hashing every pair product would otherwise hold up the driver
    fp_future = hasher.submit(fingerprint, dive, stage, cfg, cache) if fp is None else None
    stage_log = logging.getLogger(f"seafloor.{stage.name}")
    said = SummarySeen(stage.name)  # the stage's own summary line makes the runner's a debug line
    stage_log.addFilter(said)
    try:
        ctx = Context(dive=dive, cfg=cfg, force=force, client=client, log=stage_log, stage=stage.name,
                      settings_read=stage.settings, prepared=prepared.pop(stage.name, None),
                      deferred=[partial(launch, s) for s in deferred])
        deferred = []
        logger.debug("%s: settings %s", stage.name, settings_dict(cfg, stage.settings))
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        # (a stage that raises leaves through the executor, which waits for the hashing first)
        result = stage.fn(ctx) or {}
        if fp_future is not None:
            fp = fp_future.result()
        if ctx.failures and isinstance(result, dict):
            result = {**result, "n_failed": len(ctx.failures), "failed": ctx.failures}
        ctx.start_deferred()  # the stage queued no tasks of its own
        wall = time.perf_counter() - t0
        del ctx
        rss_after = _release_memory()
        report = {
            "stage": stage.name,
            "status": "done",
            "version": VERSION,
            "fingerprint": fp,
            "wall_time_s": round(wall, 3),
            "cpu_time_s": round(time.process_time() - cpu0, 3),
            "peak_rss_mb": round(peak_rss_mb(), 1),
            "rss_after_mb": round(rss_after, 1),
            "settings": settings_dict(cfg, stage.settings),
            "result": result,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        # a stage may leave out a declared output it cannot make for this dive, saying why under
        # result["not_made"] (evaluate without truth/): the job still makes every product it can
        not_made = result.get("not_made") or {} if isinstance(result, dict) else {}
        missing = [o for o in stage.outputs if not dive.path(o, make_parent=False).exists() and o not in not_made]
        if missing:
            raise StageError(f"{stage.name}: finished without writing {', '.join(missing)}")
        dive.save_report(stage.name, report)
        cache.save()
        summary = result.get("summary") if isinstance(result, dict) else None
        logger.log(logging.DEBUG if said.seen else logging.INFO, "%s: %s in %.1f s", stage.name,
                   summary or "done", wall)
        summaries.append({"stage": stage.name, "skipped": False, "wall_time_s": wall})
        return deferred
    finally:
        stage_log.removeFilter(said)
