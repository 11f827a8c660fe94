"""The stage framework: skip-if-fresh, reruns on changed inputs or settings, --from/--to, Context.map."""

import json

import pytest

from core.atomic import atomic_write_text
from pipeline.config import load_config
from pipeline.dive import Dive
from core.errors import ConfigError, StageError
from pipeline.stages import Context, Stage, run_stages, select

CALLS: list[str] = []


def _make_a(ctx):
    CALLS.append("a")
    n = ctx.cfg.run.workers
    atomic_write_text(ctx.dive.path("a_out"), f"a{n}")
    return {"summary": "wrote a"}


def _make_b(ctx):
    CALLS.append("b")
    text = ctx.dive.require("a_out").read_text()
    atomic_write_text(ctx.dive.path("b"), text + "b")
    return {"n": 1}


def _square(x, offset):
    return x * x + offset


STAGES = [Stage("a", _make_a, ["raw:raw.txt"], ["a_out"], "run"), Stage("b", _make_b, ["a_out"], ["b"])]


class _Dive(Dive):
    layout = {"a_out": "a/out.txt", "b": "b.txt", "c": "c.txt", "c_one": "c/one.txt", "c_two": "c/two.txt", "d": "d.txt",
              "reports": "reports", "cache": ".cache"}


@pytest.fixture
def dive(tmp_path):
    (tmp_path / "dive.yaml").write_text("origin: {latitude_deg: 0, longitude_deg: 0}\n")
    (tmp_path / "raw.txt").write_text("raw")
    CALLS.clear()
    return _Dive(tmp_path)


def test_fresh_stages_are_skipped(dive):
    cfg = load_config("default")
    run_stages(dive, cfg, STAGES)
    assert CALLS == ["a", "b"]
    report = json.loads((dive.products / "reports" / "b.json").read_text())
    assert report["status"] == "done" and report["result"] == {"n": 1} and report["wall_time_s"] >= 0
    run_stages(dive, cfg, STAGES)
    assert CALLS == ["a", "b"]  # nothing ran again
    run_stages(dive, cfg, STAGES, force=True)
    assert CALLS == ["a", "b", "a", "b"]


def test_changed_settings_rerun_only_what_depends_on_them(dive):
    run_stages(dive, load_config("default"), STAGES)
    CALLS.clear()
    run_stages(dive, load_config("default", None, ["run.workers=3"]), STAGES)
    assert CALLS == ["a", "b"]  # a's section changed, so its output changed, so b reran
    CALLS.clear()
    cfg = load_config("default", None, ["run.workers=3"])
    (dive.products / "b.txt").unlink()
    run_stages(dive, cfg, STAGES)
    assert CALLS == ["b"]  # a missing output makes a stage stale


def test_identical_upstream_output_keeps_downstream_fresh(dive):
    cfg = load_config("default")
    run_stages(dive, cfg, STAGES)
    CALLS.clear()
    run_stages(dive, cfg, STAGES[:1], force=True)  # rewrites a/out.txt with the same content
    run_stages(dive, cfg, STAGES)
    assert CALLS == ["a"]


def test_missing_input_is_a_clear_error(dive):
    with pytest.raises(StageError, match="input .*a/out.txt is missing"):
        run_stages(dive, load_config("default"), STAGES[1:])


def test_select_from_to():
    assert [s.name for s in select(STAGES, "b", None)] == ["b"]
    assert [s.name for s in select(STAGES, None, "a")] == ["a"]
    with pytest.raises(ConfigError, match="did you mean"):
        select(STAGES, "aa", None)


def test_context_map_serial_and_on_dask(dive):
    from dask.distributed import Client, LocalCluster

    ctx = Context(dive, load_config("default"))
    expected = [x * x + 1 for x in range(20)]
    assert ctx.map(_square, range(20), 1) == expected
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        ctx.client = client
        assert ctx.map(_square, range(20), 1) == expected


def _record(x):
    CALLS.append(str(x))
    return -x


def test_context_map_starts_the_costliest_items_first(dive):
    """With costs, one worker runs the items costliest first (the longest-processing-time rule) and the results
    still come back in the items' order."""
    from dask.distributed import Client, LocalCluster

    items = [3, 11, 0, 7, 5, 9, 1, 10, 2, 8, 4, 6]
    costs = [float(x) for x in items]
    ctx = Context(dive, load_config("default"))
    assert ctx.map(_record, items, costs=costs) == [-x for x in items]
    assert CALLS == [str(x) for x in items]  # serial: in order
    CALLS.clear()
    with pytest.raises(ValueError, match="2 costs for 12 items"):
        ctx.map(_record, items, costs=[1.0, 2.0])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        ctx.client = client
        assert ctx.map(_record, items, costs=costs) == [-x for x in items]
        assert CALLS == [str(x) for x in sorted(items, reverse=True)]


def _prepare_c(ctx):
    CALLS.append("prepare c")
    assert ctx.dive.require("a_out").read_text().startswith("a")  # started only once its input is made
    return ctx.submit_map(_square, range(5), 0)


def _make_c(ctx):
    CALLS.append(f"c {len(ctx.wait_prepared())}")
    atomic_write_text(ctx.dive.path("c"), "c")
    return {}


PREPARED = STAGES + [Stage("c", _make_c, ["b"], ["c"], prepare=_prepare_c, prepare_inputs=["a_out"])]


def test_prepare_steps_start_after_their_inputs_and_only_on_a_cluster(dive):
    from dask.distributed import Client, LocalCluster

    cfg = load_config("default")
    run_stages(dive, cfg, PREPARED)  # serial: no prepare step, the stage does it all
    assert CALLS == ["a", "b", "c 0"]
    CALLS.clear()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        # started once a is done, with the next stage to run: after it queued its own tasks (b queues none)
        run_stages(dive, cfg, PREPARED, force=True, client=client)
        assert CALLS == ["a", "b", "prepare c", "c 5"]
        CALLS.clear()
        run_stages(dive, cfg, PREPARED, client=client)  # all fresh: never started
        assert CALLS == []
        CALLS.clear()
        (dive.products / "c.txt").unlink()  # c alone to redo: its prepare step starts before it
        run_stages(dive, cfg, PREPARED, client=client)
        assert CALLS == ["prepare c", "c 5"]


def _fragile(x):
    if x % 4 == 3:
        raise ValueError(f"item {x} is broken")
    return x


def test_context_map_isolates_failing_items_serial_and_on_dask(dive):
    """With a naming function, an item whose task raises comes back as an ItemFailure with its reason and is
    recorded in ctx.failures; the others still come back, in order. Without one, the error ends the map."""
    from dask.distributed import Client, LocalCluster

    from pipeline.stages import ItemFailure

    ctx = Context(dive, load_config("default"))
    with pytest.raises(ValueError, match="item 3 is broken"):
        ctx.map(_fragile, range(8))

    def check(out):
        assert [r for r in out if not isinstance(r, ItemFailure)] == [0, 1, 2, 4, 5, 6]
        assert [(r.item, r.reason) for r in out if isinstance(r, ItemFailure)] == [
            ("cell 3", "ValueError: item 3 is broken"), ("cell 7", "ValueError: item 7 is broken")]

    check(ctx.map(_fragile, range(8), name=lambda x: f"cell {x}"))
    assert [f["item"] for f in ctx.failures] == ["cell 3", "cell 7"]
    ctx.failures.clear()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        ctx.client = client
        check(ctx.map(_fragile, range(8), name=lambda x: f"cell {x}"))
    assert len(ctx.failures) == 2


def _make_partly(ctx):
    ctx.map(_fragile, range(4), name=lambda x: f"tile {x}")
    atomic_write_text(ctx.dive.path("c_one"), "one")
    return {"not_made": {"c_two": "no truth for it"}}


def test_a_stage_may_leave_out_an_output_it_says_it_cannot_make(dive):
    """A declared output named under result["not_made"] may be absent (evaluate without truth/), the item failures
    of its maps enter its report, and the stage is then fresh; an output missing without a word is an error."""
    stage = Stage("c", _make_partly, ["raw:raw.txt"], ["c_one", "c_two"])
    run_stages(dive, load_config("default"), [stage])
    report = json.loads((dive.products / "reports" / "c.json").read_text())
    assert report["result"]["n_failed"] == 1 and report["result"]["failed"] == [
        {"item": "tile 3", "reason": "ValueError: item 3 is broken"}]
    assert run_stages(dive, load_config("default"), [stage])[0]["skipped"]
    silent = Stage("d", lambda ctx: {}, [], ["d"])
    with pytest.raises(StageError, match="finished without writing d"):
        run_stages(dive, load_config("default"), [silent])


def test_an_optional_input_is_hashed_when_present_and_not_required(dive):
    """An input named with a trailing '?' (loop_closures' dead reckoning): the stage runs without it, and its
    appearing (or changing) makes the stage stale."""
    stage = Stage("b", _make_b, ["a_out", "c?"], ["b"])
    cfg = load_config("default")
    run_stages(dive, cfg, STAGES[:1] + [stage])
    assert CALLS == ["a", "b"]
    run_stages(dive, cfg, [stage])
    assert CALLS == ["a", "b"]  # fresh
    atomic_write_text(dive.path("c"), "c")
    run_stages(dive, cfg, [stage])
    assert CALLS == ["a", "b", "b"]


def test_a_file_named_by_a_setting_is_an_input(dive):
    """'file:<setting>' (the habitat stage's labels): editing the file the setting names makes the stage stale."""
    import os

    stage = Stage("b", _make_b, ["a_out", "file:habitat.labels_csv"], ["b"], "habitat.labels_csv")
    labels = dive.root / "my_labels.csv"
    labels.write_text("image,class\n")
    cfg = load_config("default", None, ["habitat.labels_csv=my_labels.csv"])
    run_stages(dive, cfg, STAGES[:1] + [stage])
    run_stages(dive, cfg, [stage])
    assert CALLS == ["a", "b"]  # fresh
    labels.write_text("image,class\nx.tif,sand\n")
    os.utime(labels, ns=(labels.stat().st_atime_ns, labels.stat().st_mtime_ns + 10**9))
    run_stages(dive, cfg, [stage])
    assert CALLS == ["a", "b", "b"]


def _fail(ctx):
    CALLS.append("fail")
    raise RuntimeError("cell 3_4: out of memory")


def _make_c(ctx):
    CALLS.append("c")
    atomic_write_text(ctx.dive.path("c"), "c")
    return {}


def _make_d(ctx):
    CALLS.append("d")
    atomic_write_text(ctx.dive.path("d"), ctx.dive.require("c").read_text() + "d")
    return {}


def test_a_failed_stage_leaves_out_what_needs_it_and_the_others_run(dive):
    """One stage that raises costs its products and those made from them, not the job: the stages after it that
    do not need them run, and the job ends with an error naming it."""
    from pipeline.report import build_report

    stages = [Stage("a", _make_a, ["raw:raw.txt"], ["a_out"], "run"), Stage("b", _fail, ["a_out"], ["b"]),
              Stage("c", _make_c, ["raw:raw.txt"], ["c"]), Stage("d", _make_d, ["b", "c"], ["d"])]
    with pytest.raises(StageError, match="1 stage failed: b: RuntimeError: cell 3_4: out of memory; left out for "
                                         "want of their products: d"):
        run_stages(dive, load_config("default"), stages)
    assert CALLS == ["a", "fail", "c"]
    assert dive.path("c").read_text() == "c" and not dive.path("d").exists()
    reports = {s: json.loads((dive.products / "reports" / f"{s}.json").read_text()) for s in "abcd"}
    assert [reports[s]["status"] for s in "abcd"] == ["done", "failed", "done", "blocked"]
    assert reports["b"]["error"] == "RuntimeError: cell 3_4: out of memory"
    assert reports["d"]["error"] == "left out: it needs b, which b did not make"
    html = build_report(Dive(dive.root), stage_order=list("abcd"))  # the real layout, for the report's own reads
    assert "Stages that did not run to the end" in html and "cell 3_4: out of memory" in html
    # fixed, the next run redoes the failed stage and the one left out, and keeps the rest
    stages[1] = Stage("b", _make_b, ["a_out"], ["b"])
    run_stages(dive, load_config("default"), stages)
    assert CALLS == ["a", "fail", "c", "b", "d"] and dive.path("d").read_text() == "cd"
    assert "did not run to the end" not in build_report(Dive(dive.root), stage_order=list("abcd"))


def test_a_failed_check_ends_the_job(dive):
    """check's errors say that the input cannot be used: nothing after it runs."""
    stages = [Stage("check", _fail, ["raw:raw.txt"], ["a_out"]), Stage("c", _make_c, ["raw:raw.txt"], ["c"])]
    with pytest.raises(RuntimeError, match="out of memory"):
        run_stages(dive, load_config("default"), stages)
    assert CALLS == ["fail"]
