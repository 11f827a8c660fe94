"""The `check` stage: validate the dive before anything is computed, and keep what was found for the report."""

from __future__ import annotations

import html
import json

from core.atomic import atomic_write_text
from core.errors import DiveLayoutError
from pipeline.stages_nav import DEAD_RECKON_SETTINGS


def check(ctx) -> dict:
    from pipeline.inspect_dive import check_dive, format_check

    dive = ctx.dive
    res = check_dive(dive.root, n_image_pairs=3, out=dive.products, nav_cfg=ctx.cfg.nav)
    text = format_check(res)
    atomic_write_text(dive.path("check_text"), text + "\n")
    atomic_write_text(dive.path("check"), json.dumps(res.to_dict(), indent=2, default=float) + "\n")
    atomic_write_text(dive.path("check_html"), f"<pre>{html.escape(text)}</pre>\n")
    if not res.ok:
        fatal = [str(p) for p in res.problems if p.fatal]
        raise DiveLayoutError(f"{dive.root}: the dive has fatal problems (see `seafloor check`): "
                              + "; ".join(fatal[:3]))
    # the image pairs are counted once, as pairs (they are also one of the streams)
    streams = {s.name: s.count for s in res.streams if s.name != "image pairs"}
    return {
        "summary": f"{res.n_pairs} image pairs, " + ", ".join(f"{n} {k}" for k, n in streams.items()),
        "metrics": {"image pairs": res.n_pairs, "unpaired images": res.n_unpaired,
                    "usable image pairs": res.images.get("usable_pairs", 0) if res.images else 0,
                    **{f"{k} readings": n for k, n in streams.items()},
                    **{k: v["count"] for k, v in (res.images.get("problems", {}) if res.images else {}).items()},
                    **{k: v["count"] for k, v in res.navigation.items()},
                    **{f"skipped {k} lines": n for k, n in res.skipped_labels.items()}},
        "html": [str(dive.path("check_html").relative_to(dive.products))],
        "warnings": [str(p) for p in res.problems if not p.fatal],
    }


# the USBL plausibility check dead-reckons between fixes with the run's navigation settings
STAGES = [("check", check, ["raw:*"], ["check"], DEAD_RECKON_SETTINGS)]
