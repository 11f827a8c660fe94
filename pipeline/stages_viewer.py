"""The `viewer` stage: the browser viewer of the dive written into the products (viewer/index.html and its files).

viewer.build does the work from the products' paths; this stage names them. `seafloor view` serves the result.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.dive import Dive

# raw:* for the left images (thumbnails) and dive.yaml's Bayer pattern and levels
VIEWER_INPUTS = ["raw:*", "tileset", "model.crs.json?", "orthomosaic?", "bathymetry?", "class_map?", "cluster_map?",
                 "dead_reckoning.tum?", "slam.tum?", "pairs_index?"]


def viewer_inputs(dive: Dive):
    """The viewer's inputs of a dive (viewer.build.ViewerInputs): each optional one None when missing."""
    from viewer.build import ViewerInputs

    def opt(name: str) -> Path | None:
        p = dive.path(name, make_parent=False)
        return p if p.exists() else None

    return ViewerInputs(
        products=dive.products, tileset=dive.require("tileset"), frame=dive.local_frame, name=dive.spec.name,
        crs_json=opt("model.crs.json"), orthomosaic=opt("orthomosaic"), bathymetry=opt("bathymetry"),
        class_map=opt("class_map"), cluster_map=opt("cluster_map"),
        tracks={t: p for t in ("dead_reckoning", "slam") if (p := opt(f"{t}.tum"))},
        pairs_index=opt("pairs_index"), images=_left_images(opt("pairs_index")), bayer=dive.bayer,
        levels=dive.image_levels)


def _left_images(pairs_index: Path | None) -> dict[str, Path]:
    """Pair stem -> its left image (the pair_meshes index names them), for the thumbnails."""
    import json

    if pairs_index is None:
        return {}
    try:
        index = json.loads(pairs_index.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return {}  # viewer.build names the file and line when it reads the index
    return {it["stem"]: Path(it["left_image"]) for it in index if it.get("stem") and it.get("left_image")}


def write_dive_viewer(dive: Dive) -> dict:
    from viewer.build import write_viewer

    return write_viewer(viewer_inputs(dive), dive.path("viewer").parent)


def viewer(ctx) -> dict:
    res = write_dive_viewer(ctx.dive)
    layers = ", ".join(res["layers"]) or "no map layers"
    return {"summary": f"viewer/index.html: the 3D model, {layers}, {len(res['tracks'])} tracks, "
                       f"{res['n_pairs']} image footprints (open it with `seafloor view`)",
            "n_pairs": res["n_pairs"], "layers": res["layers"], "tracks": res["tracks"],
            "left_out": res["left_out"]}


STAGES = [("viewer", viewer, VIEWER_INPUTS, ["viewer", "viewer_manifest"], ())]
