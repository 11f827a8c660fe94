"""The meshing stages' caches on a small part of the tiny simulated dive: a setting a stage reads reruns it and
remakes the items that setting changes, and only those; a setting it does not read leaves it fresh.

The stereo and SLAM products are the stand-ins of tests/meshing/conftest.py (points ray-cast from the true terrain,
the true trajectory), on the dive's first pairs. The tests share one products folder and each changes one more
setting on top of the previous ones, so that no test pays for putting the others' changes back; those that run
only the first stages come last.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import pytest

MESH_STAGES = ["pair_meshes", "fuse", "texture", "lod", "ortho"]
N_PAIRS = 12
BASE = ["mesh.cell_size_m=1.0", "mesh.cell_margin_m=0.3", "mesh.voxel_size_m=0.025", "mesh.sdf_trunc_m=0.1",
        "mesh.texture_texel_m=0.01", "mesh.texture_image_scale=0.5", "mesh.view_max_candidates=4",
        "mesh.ortho_resolution_m=0.02", "mesh.bathymetry_resolution_m=0.1", "mesh.ortho_tile_px=128"]
"""Coarse settings, for a run of seconds; each test's change differs from these and from the defaults."""


def _stand_in_writer():
    """tests/meshing/conftest.py's write_stereo_stand_in (a conftest is not importable by name)."""
    path = Path(__file__).resolve().parents[1] / "meshing" / "conftest.py"
    spec = importlib.util.spec_from_file_location("_meshing_conftest_for_cache_tests", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_stereo_stand_in


@dataclass
class Products:
    """The shared products folder and the settings it was last made with."""

    dive: object
    settings: dict[str, str] = field(default_factory=dict)

    def run(self, stages: list[str] = MESH_STAGES, **change: str) -> dict[str, bool]:
        """Run `stages` with the settings changed by `change` ({name with "__" for ".": value}); which ran."""
        from pipeline.config import load_config
        from pipeline.stages import all_stages, run_stages

        self.settings.update({k.replace("__", "."): v for k, v in change.items()})
        cfg = load_config("default", None, [f"{k}={v}" for k, v in self.settings.items()])
        summaries = run_stages(self.dive, cfg, [s for s in all_stages() if s.name in stages])
        return {s["stage"]: not s["skipped"] for s in summaries}

    def files(self) -> dict[str, dict[str, tuple[int, int]]]:
        """Every per-item product by kind, {name: (inode, mtime_ns)}: a remade one is a new file."""
        from pipeline.dive import CELL_SUFFIXES

        d = self.dive
        folders = {"surface": (d.path("surfaces", make_parent=False), ".npz"),
                   "pair_mesh": (d.path("pair_meshes", make_parent=False), ".ply"),
                   "lod_tile": (d.path("tiles", make_parent=False), ".glb"),
                   "ortho_tile": (d.path("ortho_tiles", make_parent=False), ".npz")}
        out: dict[str, dict[str, tuple[int, int]]] = {}
        for kind, (folder, suffix) in folders.items():
            out[kind] = {p.name: _stamp(p) for p in folder.glob(f"*{suffix}")}
        by_length = sorted(CELL_SUFFIXES.items(), key=lambda kv: -len(kv[1]))
        for p in d.path("cells", make_parent=False).iterdir():
            kind = next((k for k, suffix in by_length if p.name.endswith(suffix)), None)
            if kind is not None:
                out.setdefault(f"cell_{kind}", {})[p.name] = _stamp(p)
        return out


def _stamp(p: Path) -> tuple[int, int]:
    st = p.stat()
    return st.st_ino, st.st_mtime_ns


def _remade(before: dict, after: dict) -> dict[str, set[str]]:
    """{kind: names of the products made again (or new)}."""
    return {kind: {n for n, s in files.items() if before.get(kind, {}).get(n) != s} for kind, files in after.items()}


@pytest.fixture(scope="module")
def products(tiny_dive, tmp_path_factory) -> Products:
    from pipeline.dive import Dive

    out = tmp_path_factory.mktemp("cache_mesh") / "products"
    _stand_in_writer()(tiny_dive, out, n_points=400)
    dive = Dive(tiny_dive, out)
    for p in sorted(dive.path("pairs", make_parent=False).glob("*.npz"))[N_PAIRS:]:
        p.unlink()
    made = Products(dive, dict(s.split("=", 1) for s in BASE))
    assert made.run() == {s: True for s in MESH_STAGES}
    files = made.files()
    assert len(files["pair_mesh"]) == N_PAIRS and len(files["cell_mesh"]) >= 4 and len(files["ortho_tile"]) >= 2
    return made


def test_every_mesh_setting_is_declared_by_a_mesh_stage():
    """No orphan setting: each field of MeshConfig enters the fingerprint of some meshing stage."""
    import dataclasses

    from meshing.config import MeshConfig
    from pipeline.config import load_config, settings_dict
    from pipeline.stages import all_stages

    cfg = load_config("default")
    declared = set().union(*(settings_dict(cfg, s.settings) for s in all_stages() if s.name in MESH_STAGES))
    fields = {f"mesh.{f.name}" for f in dataclasses.fields(MeshConfig)}
    assert fields - declared == set()
    assert all(k.startswith("mesh.") for k in declared), "the meshing stages read only mesh.* settings"


def test_a_rerun_with_the_same_settings_makes_nothing(products):
    before = products.files()
    assert products.run() == {s: False for s in MESH_STAGES}
    assert products.files() == before


def test_ortho_resolution_remakes_only_the_ortho(products):
    before = products.files()
    ran = products.run(mesh__ortho_resolution_m="0.025")
    assert ran == {"pair_meshes": False, "fuse": False, "texture": False, "lod": False, "ortho": True}
    remade = _remade(before, products.files())
    assert remade["ortho_tile"] and remade["ortho_tile"] == set(products.files()["ortho_tile"])
    assert {k: v for k, v in remade.items() if k != "ortho_tile" and v} == {}


def test_a_texture_setting_remakes_the_textured_cells_not_the_meshes(products):
    before = products.files()
    ran = products.run(mesh__view_nadir_weight="2.0")
    assert ran["texture"] and not ran["pair_meshes"] and not ran["fuse"]
    remade = _remade(before, products.files())
    for kind in ("cell_colour", "cell_texture", "cell_atlas", "cell_lod1"):
        assert remade[kind] == set(before[kind]), kind
    assert not remade["surface"] and not remade["pair_mesh"] and not remade["cell_mesh"]


def test_a_coarser_lod_level_remakes_the_tiles_not_the_textured_cells(products):
    """Texture makes LOD level 1 and reads the LOD settings, but the face fraction of level 2 changes only lod."""
    before = products.files()
    ran = products.run(mesh__lod_face_fractions="[1.0, 0.2, 0.05]")
    assert ran == {"pair_meshes": False, "fuse": False, "texture": True, "lod": True, "ortho": False}
    remade = _remade(before, products.files())
    assert remade["lod_tile"] == set(before["lod_tile"])
    assert {k: v for k, v in remade.items() if k != "lod_tile" and v} == {}


def test_a_fusion_setting_remakes_the_cells_not_the_pair_meshes(products):
    before = products.files()
    ran = products.run(["pair_meshes", "fuse"], mesh__sdf_trunc_m="0.09")
    assert ran == {"pair_meshes": False, "fuse": True}
    remade = _remade(before, products.files())
    assert remade["cell_mesh"] == set(before["cell_mesh"])
    assert not remade["surface"] and not remade["pair_mesh"]


def test_one_moved_pose_remakes_that_pair_and_its_cells_only(products):
    """A trajectory changed at one pose re-places that pair's mesh (its surface is kept) and fuses again only the
    cells that it overlaps."""
    import json

    dive = products.dive
    index = {r["stem"]: r for r in json.loads(dive.require("pairs_index").read_text())}
    stem = sorted(index)[N_PAIRS // 2]
    tum = dive.require("slam.tum")
    lines = tum.read_text().splitlines(keepends=True)
    k = min((i for i, ln in enumerate(lines) if not ln.startswith("#")),
            key=lambda i: abs(float(lines[i].split()[0]) - index[stem]["stamp_s"]))
    row = lines[k].split()
    row[1] = f"{float(row[1]) + 0.02:.6f}"
    lines[k] = " ".join(row) + "\n"
    tum.write_text("".join(lines))

    before = products.files()
    assert products.run(["pair_meshes", "fuse"]) == {"pair_meshes": True, "fuse": True}
    remade = _remade(before, products.files())
    assert remade["pair_mesh"] == {f"{stem}.ply"}
    assert not remade["surface"]
    assert 0 < len(remade["cell_mesh"]) < len(before["cell_mesh"])


def test_a_pair_setting_remakes_the_surfaces_and_pair_meshes(products):
    before = products.files()
    assert products.run(["pair_meshes"], mesh__pair_max_edge_m="0.2") == {"pair_meshes": True}
    remade = _remade(before, products.files())
    assert remade["surface"] == set(before["surface"]) and remade["pair_mesh"] == set(before["pair_mesh"])
