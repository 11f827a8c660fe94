"""End-to-end throughput of `seafloor process`: stereo pairs per second, stage by stage, peak memory.

Run by hand (it asserts nothing):
    .venv/bin/python benchmarks/bench_process.py --preset survey --dir /tmp/bench-survey
    .venv/bin/python benchmarks/bench_process.py --dir /tmp/bench-survey --scheduler-loopback   # 2-worker cluster
    # the scale benchmark (#17): three sizes at 340x256 with a Sirius image's features per pixel, side by side
    F="--process-set stereo.features.n_features=750 --label scale"
    .venv/bin/python benchmarks/bench_process.py --preset dive1k --dir /tmp/s1 $F
    .venv/bin/python benchmarks/bench_process.py --preset dive5k --dir /tmp/s2 $F
    .venv/bin/python benchmarks/bench_process.py --preset dive4h --dir /tmp/s3 $F
    .venv/bin/python benchmarks/bench_process.py --sizes /tmp/s1 /tmp/s2 /tmp/s3 --label scale
    # a run that stopped (or one made over several sittings) goes on from a stage, into the same products
    .venv/bin/python benchmarks/bench_process.py --dir /tmp/s3 $F --from texture
    .venv/bin/python benchmarks/bench_process.py --preset dive4h --dir /tmp/s3 $F --to stereo_pairs  # in sittings

It simulates the dive once (kept in --dir), then processes it into a fresh products folder and prints, per stage,
wall time, pairs per second, the driver's peak RSS (from the stage reports) and the peak RSS of the driver and all
its child processes together (Dask workers and, with --scheduler-loopback, the scheduler), sampled every 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path


def _sample(parent_pid: int, path: str, period_s: float, append: bool = False) -> None:
    """Sampler process: one CSV row every `period_s` until the parent exits or the row file's stop flag appears
    (append: after the rows of an earlier part of the run)."""
    import psutil

    parent, me = psutil.Process(parent_pid), os.getpid()
    stop = Path(path + ".stop")
    last = psutil.cpu_times()
    append = append and Path(path).exists()
    # written as it goes, so that the figures survive a run that dies (e.g. killed for memory)
    with open(path, "a" if append else "w") as f:
        if not append:
            f.write("unix_time_s,total_rss_mb,cores_busy\n")
        while parent.is_running() and not stop.exists():
            time.sleep(period_s)
            now = psutil.cpu_times()
            busy = now.user + now.nice + now.system - last.user - last.nice - last.system
            total_cpu = sum(now) - sum(last)
            last = now
            cores = busy / total_cpu * psutil.cpu_count() if total_cpu > 0 else float("nan")
            total = 0
            for p in [parent, *parent.children(recursive=True)]:
                try:
                    if p.pid != me:
                        total += p.memory_info().rss
                except psutil.Error:
                    pass
            f.write(f"{time.time():.2f},{total / 1e6:.1f},{cores:.2f}\n")
            f.flush()


class _MemorySampler:
    """Total RSS of this process and all its descendants, and the cores busy on the whole machine (user + system
    time over the interval, so idle cores show where a stage leaves the machine waiting), sampled every
    `period_s` (seconds since the epoch, MB, cores).

    The sampling runs in its own process: a thread of this one starves while a long C++ call holds the GIL (GTSAM's
    optimisation in bundle_adjust), and would miss that stage's memory peak and idle cores."""

    def __init__(self, path: Path, period_s: float = 0.5) -> None:
        self.path, self.period_s, self.samples, self._proc = path, period_s, [], None

    @classmethod
    def load(cls, path: Path) -> "_MemorySampler":
        s = cls(path)
        s.samples = [tuple(map(float, line.split(","))) for line in path.read_text().splitlines()[1:] if line]
        s.samples = [x if len(x) == 3 else (*x, float("nan")) for x in s.samples]  # files from before cores_busy
        return s

    def start(self, append: bool = False) -> None:
        import multiprocessing

        Path(str(self.path) + ".stop").unlink(missing_ok=True)
        self._proc = multiprocessing.get_context("spawn").Process(
            target=_sample, args=(os.getpid(), str(self.path), self.period_s, append), daemon=True)
        self._proc.start()

    def stop(self) -> None:
        flag = Path(str(self.path) + ".stop")
        flag.touch()
        self._proc.join()
        flag.unlink(missing_ok=True)
        self.samples = self.load(self.path).samples

    def peak_mb(self, t0: float = -float("inf"), t1: float = float("inf")) -> float:
        inside = [mb for t, mb, _ in self.samples if t0 <= t <= t1]
        return max(inside, default=0.0)

    def mean_cores(self, t0: float = -float("inf"), t1: float = float("inf")) -> float:
        inside = [c for t, _, c in self.samples if t0 <= t <= t1 and c == c]
        return sum(inside) / len(inside) if inside else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="survey")
    ap.add_argument("--dir", default="/tmp/seafloor-bench")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler-loopback", action="store_true", help="run on a separate 2-worker Dask cluster")
    ap.add_argument("--set", dest="sim_set", action="append", default=[], help="simulation overrides")
    ap.add_argument("--process-set", dest="process_set", action="append", default=[], metavar="KEY=VALUE",
                    help="processing overrides, as `seafloor process --set` (the same for every size compared)")
    ap.add_argument("--label", default=None, help="products-bench-LABEL and bench-memory-LABEL.csv (default: "
                    "local or cluster)")
    ap.add_argument("--sizes", nargs="+", metavar="DIVE",
                    help="print the markdown table of earlier runs on these dives (sizes side by side) and exit; "
                         "DIVE@LABEL reads that dive's run of another --label")
    ap.add_argument("--from", dest="start", metavar="STAGE", default=None,
                    help="go on with a run from this stage, in the same products folder (the memory samples are "
                         "appended): a run that stopped, or one made stage by stage over several sittings")
    ap.add_argument("--to", dest="stop", metavar="STAGE", default=None,
                    help="stop after this stage (go on later with --from the next one)")
    ap.add_argument("--force", action="store_true", help="with --from: redo those stages even when fresh (a change "
                                                         "in the code, which no fingerprint sees)")
    ap.add_argument("--table-only", action="store_true",
                    help="print the table of an earlier run (its reports and memory samples) without processing")
    args = ap.parse_args()

    from pipeline.cli import main as cli_main
    from pipeline.logs import configure_logging
    from pipeline.runner import process_dive, start_loopback_cluster, stop_loopback_cluster

    configure_logging(quiet=True)
    if args.sizes:
        print(sizes_table([Path(d) for d in args.sizes], args.label or ("cluster" if args.scheduler_loopback
                                                                         else "local")))
        return
    dive = Path(args.dir)
    if not (dive / "dive.yaml").exists():
        t = time.perf_counter()
        sim_args = ["simulate", "--preset", args.preset, str(dive)]
        for s in args.sim_set:
            sim_args += ["--set", s]
        rc = cli_main(sim_args)
        if rc:
            sys.exit(rc)
        print(f"simulated {args.preset} in {time.perf_counter() - t:.0f} s")
    label = args.label or ("cluster" if args.scheduler_loopback else "local")
    out = dive / f"products-bench-{label}"
    memory_csv = dive / f"bench-memory-{label}.csv"
    wall = None
    if args.table_only:
        sampler = _MemorySampler.load(memory_csv)
    else:
        if args.start is None:
            shutil.rmtree(out, ignore_errors=True)
        procs: list[subprocess.Popen] = []
        scheduler = None
        if args.scheduler_loopback:
            scheduler, procs = start_loopback_cluster(dive, args.workers)
        sampler = _MemorySampler(memory_csv)
        sampler.start(append=args.start is not None)
        try:
            t0 = time.perf_counter()
            process_dive(str(dive), out=str(out), scheduler=scheduler, workers=args.workers,
                         overrides=args.process_set, start=args.start, stop=args.stop, force=args.force)
            wall = time.perf_counter() - t0
        finally:
            sampler.stop()
            stop_loopback_cluster(procs)
    n_pairs, rows = stage_rows(dive, out, sampler)
    print(f"\n{dive.name}: {n_pairs} pairs, {os.cpu_count()} cores, "
          f"{'loopback cluster' if args.scheduler_loopback else 'local cluster'} with {args.workers} workers")
    print(f"{'stage':16s} {'wall s':>8s} {'pairs/s':>8s} {'driver max so far MB':>21s} {'all processes peak MB':>22s}"
          f" {'cores busy':>10s}")
    for r in rows:
        w = r["wall_s"]
        print(f"{r['stage']:16s} {w:8.1f} {n_pairs / w if w else float('inf'):8.1f} {r['driver_mb']:21.0f} "
              f"{r['peak_mb']:22.0f} {r['cores']:10.2f}")
    if args.start is not None or args.stop is not None or wall is None:  # --from, --to, --table-only: the sum
        wall = sum(r["wall_s"] for r in rows)
    print(f"{'total':16s} {wall:8.1f} {n_pairs / wall:8.2f} {'':21s} {sampler.peak_mb():22.0f} "
          f"{sampler.mean_cores():10.2f}")


def stage_rows(dive: Path, out: Path, sampler: "_MemorySampler") -> tuple[int, list[dict]]:
    """The dive's pair count and, per stage in the order they ran, wall time, the driver's peak RSS so far (from
    the stage report), the peak RSS of all processes and the mean busy cores over the stage (from the samples)."""
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav

    reports = []
    for path in sorted((out / "reports").glob("*.json")):
        r = json.loads(path.read_text())
        if "wall_time_s" not in r:  # sub-reports (report_previews, ...), not stages
            continue
        reports.append((r.get("finished_utc", ""), path.stem, r["wall_time_s"], r.get("peak_rss_mb")))
    reports.sort()
    rows = []
    for finished, name, w, rss in reports:
        t1 = datetime.strptime(finished, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc).timestamp() + 1.0
        rows.append({"stage": name, "wall_s": w, "driver_mb": rss or 0.0,
                     "peak_mb": sampler.peak_mb(t1 - w - 2.0, t1), "cores": sampler.mean_cores(t1 - w - 1.0, t1 - 1.0)})
    return len(load_nav(dive, load_dive_spec(dive / "dive.yaml")).images), rows


def sizes_table(dives: list[Path], label: str = "local") -> str:
    """Markdown: per stage, wall time, ms per pair and peak memory of all processes at each dive's size (runs made
    earlier by this script, read from their reports and memory samples), and the largest's time per pair over the
    smallest's."""
    runs = []
    for d in dives:
        d, lab = (Path(str(d).rsplit("@", 1)[0]), str(d).rsplit("@", 1)[1]) if "@" in str(d) else (d, label)
        out, mem = d / f"products-bench-{lab}", d / f"bench-memory-{lab}.csv"
        sampler = _MemorySampler.load(mem)
        n, rows = stage_rows(d, out, sampler)
        runs.append((d.name, n, {r["stage"]: r for r in rows}, sampler))
    runs.sort(key=lambda r: r[1])
    stages = list(runs[-1][2])
    head = "| stage | " + " | ".join(f"{name} ({n:,} pairs): s, ms/pair, GB" for name, n, _, _ in runs)
    head += f" | ms/pair, {runs[-1][0]} / {runs[0][0]} |"
    lines = [head, "|---" * (len(runs) + 2) + "|"]

    def cell(rows, st, n):
        r = rows.get(st)
        return "-" if r is None else f"{r['wall_s']:.0f} s, {1e3 * r['wall_s'] / n:.1f}, {r['peak_mb'] / 1e3:.1f}"

    def ratio(st):
        a, b = runs[0][2].get(st), runs[-1][2].get(st)
        if not a or not b or a["wall_s"] <= 0:
            return "-"
        return f"{(b['wall_s'] / runs[-1][1]) / (a['wall_s'] / runs[0][1]):.2f}"

    for st in stages:
        lines.append(f"| {st} | " + " | ".join(cell(rows, st, n) for _, n, rows, _ in runs) + f" | {ratio(st)} |")
    tot = [(sum(r["wall_s"] for r in rows.values()), n, s.peak_mb()) for _, n, rows, s in runs]
    lines.append("| **total** | " + " | ".join(f"{w:.0f} s, {1e3 * w / n:.1f}, {m / 1e3:.1f}" for w, n, m in tot)
                 + f" | {(tot[-1][0] / tot[-1][1]) / (tot[0][0] / tot[0][1]):.2f} |")
    return "\n".join(lines)

if __name__ == "__main__":
    main()
