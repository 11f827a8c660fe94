"""The dive report is self-contained, opens with the dive at a glance, speaks in words with units, repeats nothing,
links every product and zooms its maps to the survey; the log says each thing once."""

import json
import logging
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from pipeline.dive import Dive
from pipeline.report import build_report, format_value, label, tidy_text


class _Text(HTMLParser):
    """The report's visible text, line by line (a paragraph, a table row, a list item, a heading, a caption), with
    what lies in <code> (paths, setting names, commands) and <style> left out."""

    BLOCKS = {"p", "tr", "li", "h1", "h2", "h3", "figcaption", "summary", "div"}

    def __init__(self):
        super().__init__()
        self.lines, self.cur, self.skip, self.hrefs, self.h2 = [], [], 0, [], []
        self._in_h2 = False

    def handle_starttag(self, tag, attrs):
        if tag in ("code", "style"):
            self.skip += 1
        if tag == "a":
            self.hrefs.append(dict(attrs).get("href", ""))
        if tag in self.BLOCKS:
            self._flush()
        self._in_h2 = tag == "h2" or self._in_h2

    def handle_endtag(self, tag):
        if tag in ("code", "style"):
            self.skip -= 1
        if tag in ("td", "th"):
            self.cur.append(" | ")
        if tag in self.BLOCKS:
            if tag == "h2":
                self.h2.append("".join(self.cur).strip())
                self._in_h2 = False
            self._flush()

    def handle_data(self, data):
        if not self.skip:
            self.cur.append(data)

    def _flush(self):
        line = re.sub(r"\s+", " ", "".join(self.cur)).strip(" |")
        if line:
            self.lines.append(line)
        self.cur = []


def _parse(text: str) -> _Text:
    p = _Text()
    p.feed(text)
    p._flush()
    return p


def _figure(path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    fig.savefig(path)
    plt.close(fig)


def _write(dive, stage, result, **extra):
    rep = {"stage": stage, "status": "done", "wall_time_s": 0.2046, "cpu_time_s": 0.1234567, "peak_rss_mb": 300.04,
           "finished_utc": "2026-01-01T00:00:00Z", "settings": {"mesh.voxel_size_m": 0.02, "nav.robust_k": 3.0},
           "result": result, **extra}
    dive.reports_dir.mkdir(parents=True, exist_ok=True)
    (dive.reports_dir / f"{stage}.json").write_text(json.dumps(rep))


@pytest.fixture
def processed(tmp_path):
    """A products folder with the stage reports that a run leaves, with raw keys and unrounded floats in them."""
    from core.trajectory import Trajectory, write_tum

    dive = Dive(tmp_path, tmp_path)
    t = np.arange(50.0)
    for stem, wobble in (("dead_reckoning", 0.3), ("slam", 0.0)):
        T = np.tile(np.eye(4), (50, 1, 1))
        T[:, 0, 3] = 10 * np.sin(t / 8) + wobble * t / 50
        T[:, 1, 3] = t / 5
        T[:, 2, 3] = 28.0
        write_tum(dive.trajectory(stem), Trajectory(t, T))
    _figure(tmp_path / "nav" / "tracks.png")
    (tmp_path / "nav" / "frag.html").write_text("<p id='frag'>fragment</p>")
    _write(dive, "check", {"summary": "483 image pairs, 1200 DVL", "metrics": {"image pairs": 483, "DVL readings": 1200}})
    _write(dive, "stereo_pairs", {"summary": "483 pairs (0 already done, 2 skipped)", "n_pairs": 483, "n_skipped": 2,
                                  "n_skipped_existing": 0, "skipped_reasons": {"blank image": 2},
                                  "skipped": [{"item": "pair a", "reason": "blank image"},
                                              {"item": "pair b", "reason": "blank image"}],
                                  "points_per_pair_median": 2793.0, "wall_s": 0.2046})
    _write(dive, "loop_closures", {"summary": "290 of 337 loop closures accepted, registration error median "
                                              "0.004700759697647509 m", "n_accepted": 290, "n_hypotheses": 337,
                                   "registration_error_median_m": {"dead_reckoning": 0.2882285007397395,
                                                                   "slam_pose_graph": 0.004700759697647509}})
    _write(dive, "fuse", {"summary": "8 cells", "n_triangles": 2175063, "peak_rss_mb_cells": 812.123456,
                          "s_per_pair": 0.25934})
    _write(dive, "slam_initial", {"summary": "400 poses", "metrics": {"ate_aligned_m": 0.0123},
                                  "figures": ["nav/tracks.png"], "html": ["nav/frag.html"],
                                  "warnings": ["3 USBL outliers"]})
    return dive


def _build(dive):
    outputs = {"dead_reckoning": ["dead_reckoning.tum", "dead_reckoning.csv"], "bundle_adjust": ["slam.tum"],
               "ortho": ["orthomosaic"], "report": ["report"]}
    return build_report(dive, "demo", ["check", "slam_initial", "stereo_pairs", "loop_closures", "fuse"], outputs)


def test_report_inlines_figures_and_opens_with_the_dive_at_a_glance(processed):
    text = _build(processed)
    page = _parse(text)
    assert "data:image/png;base64," in text and "src='nav/" not in text  # inlined, not linked
    assert "id='frag'" in text and "3 USBL outliers" in text
    assert page.h2[0] == "The dive at a glance"
    glance = text.index("The dive at a glance")
    assert all(glance < text.index(h) for h in ("Stereo pairs</h2>", "Processing details"))
    # the figures at a glance, in words with units
    for want in ("Track length", "Images | 483 stereo pairs: 481 used, 2 skipped (2 blank image)",
                 "Loop closures | 290 accepted of 337 tried", "4.7 mm", "Camera depth | 28 m throughout",
                 "SLAM against dead reckoning"):
        assert any(want in line for line in page.lines), want
    # processing details folded away at the end
    assert text.index("<details>") > text.index("Volumetric fusion</h2>") and "205 ms" not in text
    details = text[text.index("<details>"):]
    assert "0.205 s" in details and "300 MB" in details and "mesh.voxel_size_m" in details


def test_report_speaks_in_words_with_units_and_says_nothing_twice(processed):
    page = _parse(_build(processed))
    visible = "\n".join(page.lines)
    # no raw keys (paths, settings and commands are in <code>, left out here)
    raw = re.findall(r"\b[a-z0-9]+_[a-z0-9_]+\b", visible)
    assert not raw, raw
    # no number with more digits than it means
    long = [m for m in re.findall(r"\d+\.\d+", visible) if len(m.replace(".", "").lstrip("0")) > 4]
    assert not long, long
    for want in ("Absolute trajectory error (aligned) | 12.3 mm", "Peak memory of a cell's worker | 812 MB",
                 "Time per pair | 0.259 s", "Stereo points per pair, median | 2,793"):
        assert want in page.lines, want
    lines = [line for line in page.lines if len(line) > 15]
    dupes = sorted({line for line in lines if lines.count(line) > 1})
    assert not dupes, dupes


def test_report_links_every_product_with_what_opens_it(processed):
    text = _build(processed)
    page = _parse(text)
    rows = {line.split(" | ")[0]: line for line in page.lines if " | " in line}
    assert "evo" in rows["Dead-reckoning track (TUM)"] and "spreadsheet" in rows["Dead-reckoning track (CSV)"]
    assert "QGIS" in rows["Orthomosaic"] and "not made yet" in rows["Orthomosaic"]
    links = [h for h in page.hrefs if h and not h.startswith(("http", "#"))]
    assert "nav/slam.tum" in links and "report.html" in links
    assert all((processed.products / h).exists() for h in links if h != "report.html"), links
    assert "ortho/orthomosaic.tif" not in links  # not made: named, not linked


def test_quantities_in_words():
    assert format_value(0.004700759697647509, "m") == "4.7 mm"
    assert format_value(2.4273, "m") == "2.43 m" and format_value(1234.5, "m") == "1.23 km"
    assert format_value(0.973, "%") == "97.3 %" and format_value(280.6, "MB") == "281 MB"
    assert format_value(57.239, "s") == "57.2 s" and format_value(317.6, "s") == "5 min 18 s"
    assert format_value(1369000.1, "") == "1,369,000" and format_value(2.6e-06, "deg") == "2.6e-06 deg"
    assert format_value([1.3413, 1.0085, 0.9046], "per m") == "1.34, 1.01, 0.905 per m"
    assert label("peak_rss_mb_cells") == ("peak memory of a cell's worker", "MB")
    assert label("n_skipped_existing")[0] == "items kept from an earlier run"
    assert label("slam ate_aligned_m") == ("SLAM absolute trajectory error (aligned)", "m")
    assert label("registration_time_s") == ("registration time", "s")
    assert tidy_text("error median 0.014766255245984522 m in 194.4 s") == "error median 14.8 mm in 194.4 s"


def test_map_at_a_glance_zooms_to_the_survey_not_a_far_usbl_fix(processed, tmp_path):
    from pipeline.stages_report import glance_map

    t = np.arange(50.0)
    survey_ne = np.column_stack([10 * np.sin(t / 8), t / 5])
    fixes = np.vstack([survey_ne[::5] + 0.5, [[480.0, -300.0]]])  # one fix 560 m away
    made = glance_map(processed, tmp_path / "report" / "glance_map.png", usbl_ne=fixes)
    assert made is not None and (tmp_path / "report" / "glance_map.png").stat().st_size > 1000
    x0, x1, y0, y1 = made["limits"]
    ox, oy = made["origin"]
    east, north = survey_ne[:, 1] - ox, survey_ne[:, 0] - oy
    # the survey fills the frame (east 0-10 m, north +-10 m), the far fix is marked at its edge
    assert x0 <= east.min() and x1 >= east.max() and y0 <= north.min() and y1 >= north.max()
    assert (x1 - x0) < 2 * np.ptp(east) + 4 and (y1 - y0) < 2 * np.ptp(north) + 4
    assert made["n_marked"] == 1


def test_track_plot_zooms_to_the_tracks_and_marks_a_far_fix(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.trajectory import Trajectory
    from navigation import plots

    t = np.arange(40.0)
    T = np.tile(np.eye(4), (40, 1, 1))
    T[:, 0, 3], T[:, 1, 3] = np.sin(t / 6) * 5, t / 4
    fixes = np.array([[0.0, 1.0], [3.0, 5.0], [-400.0, 900.0]])
    captured = {}
    real_save = plots._save

    def keep(fig, path):
        captured["xlim"], captured["ylim"] = fig.axes[0].get_xlim(), fig.axes[0].get_ylim()
        return real_save(fig, path)

    plots._save = keep
    try:
        plots.plot_tracks(tmp_path / "tracks.png", {"slam": Trajectory(t, T)}, usbl_ne=fixes)
    finally:
        plots._save = real_save
        plt.close("all")
    assert captured["xlim"][1] < 20 and captured["ylim"][0] > -20  # not out to the fix 985 m away


def test_log_says_each_thing_once(tmp_path):
    from pipeline.logs import add_log_file, configure_logging

    root = logging.getLogger()
    before = list(root.handlers)
    try:
        configure_logging(log_dir=tmp_path)
        add_log_file(tmp_path)  # the runner adds the dive's log again: still one handler
        log = logging.getLogger("seafloor.test_once")
        for _ in range(3):
            log.info("dead_reckoning: 601 samples, 47 m in 100 s")
        log.warning("a warning said twice is said twice")
        log.warning("a warning said twice is said twice")
        for h in root.handlers:
            h.flush()
        text = (tmp_path / "seafloor.log").read_text()
        assert text.count("601 samples") == 1 and text.count("said twice is") == 2
        mine = [h for h in root.handlers if isinstance(h, logging.FileHandler)
                and h.baseFilename == str((tmp_path / "seafloor.log").resolve())]
        assert len(mine) == 1
    finally:
        for h in list(root.handlers):
            if h not in before:
                root.removeHandler(h)
                h.close()


def test_runner_says_a_stage_summary_once(tmp_path, caplog):
    """A stage that logs its own summary line is not summarised again by the runner (at INFO)."""
    from pipeline.logs import SummarySeen

    log = logging.getLogger("seafloor.fuse_test")
    seen = SummarySeen("fuse_test")
    log.addFilter(seen)
    with caplog.at_level(logging.INFO):
        log.info("fuse_test: 8 cells -> 1,097,656 vertices")
    log.removeFilter(seen)
    assert seen.seen
