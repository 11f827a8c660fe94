"""The import graph points down: core < algorithms < simulation < pipeline (docs/architecture.md).

Run this file as a script (`.venv/bin/python tests/test_architecture.py`) to rewrite the generated part of
docs/architecture.md after a change of the graph; the last test fails while that part is stale.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "architecture.md"

LAYERS = {
    "core": 0,
    "navigation": 1, "stereo": 1, "meshing": 1, "habitat": 1,
    "simulation": 2, "mosaic": 2, "viewer": 2,
    "pipeline": 3,
}
"""A package may import its own modules and those of packages on lower floors, never a package on its own floor
or above. New packages (habitat/, mosaic/, ...) must be given their floor here."""

CLI = ("pipeline.cli", "pipeline.commands")
TRUTH_READERS = {"pipeline.stages_evaluate", "pipeline.evaluate"}
PRODUCT_DIRS = ("check/", "nav/", "stereo/", "meshing/", "ortho/", "evaluation/", "report/", "reports/", "habitat/", "mosaic/", "viewer/")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def _imports(path: Path, module: str) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import of a seafloor package, lazy ones included."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".")
                is_pkg = path.name == "__init__.py"
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((target, [a.name for a in node.names], node.lineno))
    return [(t, n, line) for t, n, line in out if t.split(".")[0] in LAYERS]


def import_graph() -> dict[tuple[str, str], list[str]]:
    """(importing package, imported package) -> the importing modules' `module:line -> target` entries."""
    graph: dict[tuple[str, str], list[str]] = defaultdict(list)
    for module, path in _modules().items():
        for target, _, line in _imports(path, module):
            a, b = module.split(".")[0], target.split(".")[0]
            if a != b:
                graph[(a, b)].append(f"{module}:{line} -> {target}")
    return dict(graph)


def test_every_import_points_down():
    up = [e for (a, b), entries in import_graph().items() if LAYERS[b] >= LAYERS[a] for e in entries]
    assert not up, "imports that do not point down (docs/architecture.md):\n" + "\n".join(up)


def test_only_the_cli_imports_the_cli():
    bad = []
    for module, path in _modules().items():
        if module.startswith(CLI):
            continue
        for target, _, line in _imports(path, module):
            if target.startswith(CLI):
                bad.append(f"{module}:{line} -> {target}")
    assert not bad, "modules below the CLI that import it:\n" + "\n".join(bad)


def test_no_module_takes_another_modules_private_names():
    bad = []
    for module, path in _modules().items():
        for target, names, line in _imports(path, module):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private and target != module:
                bad.append(f"{module}:{line} takes {', '.join(private)} from {target}")
    assert not bad, "\n".join(bad)


def _pipeline_modules_but_dive() -> dict[str, Path]:
    return {m: p for m, p in _modules().items() if m.startswith("pipeline") and m != "pipeline.dive"}


def test_only_evaluate_reads_truth():
    bad = []
    for module, path in _modules().items():
        if module in TRUTH_READERS or not module.startswith("pipeline"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr == "truth_dir" and module != "pipeline.dive":
                bad.append(f"{module}:{node.lineno} reads Dive.truth_dir")
    assert not bad, "only evaluate may read truth/:\n" + "\n".join(bad)


def test_pipeline_code_builds_no_product_path_by_string():
    """Dive owns every product path by name (pipeline.dive.LAYOUT and its methods): no other module of pipeline/
    spells one (help texts, with spaces, may name them)."""
    bad = []
    for module, path in _pipeline_modules_but_dive().items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and node.value.startswith(PRODUCT_DIRS) and not any(c.isspace() for c in node.value):
                bad.append(f"{module}:{node.lineno} {node.value!r}")
            elif isinstance(node, ast.Attribute) and node.attr == "product":
                bad.append(f"{module}:{node.lineno} .product(...)")
            elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) \
                    and isinstance(node.left, ast.Attribute) and node.left.attr == "products":
                bad.append(f"{module}:{node.lineno} products / ...")
    assert not bad, "paths built by string in stage code:\n" + "\n".join(bad)


def test_every_stage_names_known_products_and_settings():
    from pipeline.config import load_config, settings_dict
    from pipeline.dive import LAYOUT
    from pipeline.stages import all_stages

    cfg = load_config("default")
    for s in all_stages():
        for name in [*(i.rstrip("?") for i in s.inputs), *s.outputs, *s.prepare_inputs]:
            assert name.startswith(("raw:", "file:")) or name in LAYOUT, f"{s.name}: {name!r} is not a product name"
        settings_dict(cfg, s.settings)  # raises on a pattern that names no setting


# --- docs/architecture.md --------------------------------------------------------------------------------------

BEGIN, END = "<!-- import graph: begin (generated by tests/test_architecture.py) -->", "<!-- import graph: end -->"


def graph_markdown() -> str:
    graph = import_graph()
    floors = sorted(set(LAYERS.values()), reverse=True)
    lines = ["| floor | package | imports (modules importing it) |", "|---|---|---|"]
    for f in floors:
        for pkg in sorted(p for p, v in LAYERS.items() if v == f):
            deps = sorted(((b, len({e.split(':')[0] for e in es})) for (a, b), es in graph.items() if a == pkg),
                          key=lambda t: (-LAYERS[t[0]], t[0]))
            arrows = ", ".join(f"{b} ({n})" for b, n in deps) or "nothing of seafloor"
            lines.append(f"| {f} | `{pkg}/` | {arrows} |")
    mermaid = ["```mermaid", "flowchart TD"]
    for (a, b), es in sorted(graph.items(), key=lambda kv: (-LAYERS[kv[0][0]], kv[0])):
        mermaid.append(f"  {a} -->|{len({e.split(':')[0] for e in es})}| {b}")
    mermaid.append("```")
    return "\n".join([BEGIN, *lines, "", *mermaid, END])


def test_architecture_doc_shows_the_current_graph():
    text = DOC.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, f"{DOC}: generated import graph markers missing"
    current = text[text.index(BEGIN): text.index(END) + len(END)]
    assert current == graph_markdown(), f"{DOC} is stale: run `.venv/bin/python tests/test_architecture.py`"


if __name__ == "__main__":
    text = DOC.read_text(encoding="utf-8")
    new = text[: text.index(BEGIN)] + graph_markdown() + text[text.index(END) + len(END):]
    DOC.write_text(new, encoding="utf-8")
    print(f"wrote {DOC}")
    sys.exit(0)
