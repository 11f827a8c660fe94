"""The dive report is self-contained and shows what the stages reported."""

import json

from pipeline.dive import Dive
from pipeline.report import build_report


def test_report_inlines_figures_and_lists_stage_times(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (tmp_path / "reports").mkdir()
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    (tmp_path / "nav").mkdir()
    fig.savefig(tmp_path / "nav" / "tracks.png")
    (tmp_path / "nav" / "frag.html").write_text("<p id='frag'>fragment</p>")
    rep = {"stage": "slam_initial", "status": "done", "wall_time_s": 12.5, "cpu_time_s": 20.0, "peak_rss_mb": 300,
           "result": {"summary": "400 poses", "metrics": {"ate_aligned_m": 0.0123},
                      "figures": ["nav/tracks.png"], "html": ["nav/frag.html"], "warnings": ["3 USBL outliers"]}}
    (tmp_path / "reports" / "slam_initial.json").write_text(json.dumps(rep))
    text = build_report(Dive(tmp_path, tmp_path), "demo", ["slam_initial"])
    assert "data:image/png;base64," in text and "src='nav/" not in text  # inlined, not linked
    assert "ate_aligned_m" in text and "0.0123" in text and "id='frag'" in text
    assert "3 USBL outliers" in text and "12.5" in text


def test_report_lists_every_declared_product_and_why_one_is_missing(tmp_path):
    dive = Dive(tmp_path, tmp_path)
    dive.trajectory("slam").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "reports").mkdir()
    rep = {"stage": "evaluate", "status": "done", "wall_time_s": 1.0,
           "result": {"summary": "no truth", "not_made": {"evaluation": "no truth/ folder"}}}
    (tmp_path / "reports" / "evaluate.json").write_text(json.dumps(rep))
    text = build_report(dive, "demo", [], {"bundle_adjust": ["slam.tum"], "evaluate": ["evaluation"],
                                           "ortho": ["orthomosaic"]})
    assert "<a href='nav/slam.tum'>nav/slam.tum</a>" in text
    assert "evaluation/truth.json" in text and "not made: no truth/ folder" in text
    assert "ortho/orthomosaic.tif" in text and "not made yet" in text
