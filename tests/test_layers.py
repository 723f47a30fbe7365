"""The package's import structure: no cycle between modules, no lower layer importing a higher one.

Every ``import`` of a ``hoisynth`` module counts, at module level or inside a function (a
deferred import is still a dependency; it only runs later), ``TYPE_CHECKING`` blocks included.
The layers, lowest first, are the ones README.md's layout section lists; a module may import
modules of its own layer and of the layers below.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

#: Lowest first. The root package ``hoisynth`` (its ``__init__``: ``__version__`` and two lazy
#: re-exports) sits on top with the CLI.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "_io", "_pickle", "_version", "threads"),
    ("geometry", "hands"),
    ("data",),
    ("text", "models"),
    ("generative",),
    ("training",),
    ("pipeline", "refine", "refine_track"),
    ("eval", "viz"),
    ("sim", "reconstruct", "scene"),
    ("cli", "hoisynth"),
)


def module_files(src: Path = SRC) -> dict[str, Path]:
    """Dotted module name -> file of every module under ``src/hoisynth``."""
    out = {}
    for path in sorted((src / "hoisynth").rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported hoisynth module, line) of every import statement in the file. ``from A import
    b`` names module ``A.b`` when that is a module, else ``A``. Importing ``hoisynth.a.b.c``
    runs the packages ``hoisynth.a`` and ``hoisynth.a.b`` first, so those count too (not the
    importer's own packages, which are already running, nor the root ``hoisynth``, whose
    ``__init__`` imports only ``_version``; its two re-exports are lazy)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names
            ]
        else:
            continue
        found += [(t, node.lineno) for t in targets if t in modules and t != name]
    own = {name.rsplit(".", k)[0] for k in range(name.count(".") + 1)}
    parents = [
        (".".join(t.split(".")[:k]), line) for t, line in found for k in range(2, t.count(".") + 1)
    ]
    return found + [(p, line) for p, line in parents if p in modules and p not in own]


def layer_of(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "hoisynth"
    for level, names in enumerate(LAYERS):
        if top in names:
            return level
    raise AssertionError(
        f"{module} is in no layer; add {top!r} to LAYERS here and to README.md's layout section"
    )


def import_graph(src: Path = SRC) -> dict[str, dict[str, int]]:
    """module -> {imported module: first line}."""
    modules = module_files(src)
    graph: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        edges: dict[str, int] = {}
        for target, line in imports_of(name, path, modules):
            edges.setdefault(target, line)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def back_edges(graph: dict[str, dict[str, int]]) -> list[str]:
    """``a (line) -> b`` for every import of a higher layer's module."""
    return [
        f"{a}:{line} imports {b} (layer {layer_of(b)} above {layer_of(a)})"
        for a, edges in sorted(graph.items())
        for b, line in sorted(edges.items())
        if layer_of(b) > layer_of(a)
    ]


def test_the_checks_find_a_cycle_and_a_back_edge(tmp_path: Path) -> None:
    pkg = tmp_path / "hoisynth"
    (pkg / "data").mkdir(parents=True)
    (pkg / "pipeline").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("")
    (pkg / "data" / "a.py").write_text("def f():\n    from hoisynth.pipeline import core\n")
    (pkg / "data" / "b.py").write_text("from . import a\n")
    (pkg / "pipeline" / "__init__.py").write_text("from hoisynth.pipeline.core import X\n")
    (pkg / "pipeline" / "core.py").write_text("from hoisynth.data import b\nX = 1\n")
    graph = import_graph(tmp_path)
    assert graph["hoisynth.data.b"] == {"hoisynth.data.a": 1}
    assert graph["hoisynth.pipeline"] == {"hoisynth.pipeline.core": 1}
    assert cycles(graph) == [
        ["hoisynth.data.a", "hoisynth.data.b", "hoisynth.pipeline", "hoisynth.pipeline.core"]
    ]
    assert back_edges(graph) == [
        "hoisynth.data.a:2 imports hoisynth.pipeline (layer 6 above 2)",
        "hoisynth.data.a:2 imports hoisynth.pipeline.core (layer 6 above 2)",
    ]


def test_a_cycle_through_a_package_init_counts(tmp_path: Path) -> None:
    """``t`` imports only ``models.v``, but that runs ``models/__init__``, which imports ``u``,
    which imports ``t``: a loop no import statement names alone."""
    pkg = tmp_path / "hoisynth"
    for sub in ("models", "text"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "models" / "__init__.py").write_text("from hoisynth.models.u import U\n")
    (pkg / "models" / "u.py").write_text("from hoisynth.text import t\nU = 1\n")
    (pkg / "models" / "v.py").write_text("V = 1\n")
    (pkg / "text" / "t.py").write_text("from hoisynth.models.v import V\n")
    graph = import_graph(tmp_path)
    assert graph["hoisynth.text.t"] == {"hoisynth.models.v": 1, "hoisynth.models": 1}
    assert graph["hoisynth.models.u"] == {"hoisynth.text.t": 1, "hoisynth.text": 1}
    assert graph["hoisynth.models"] == {"hoisynth.models.u": 1}  # not its own package
    assert cycles(graph) == [["hoisynth.models", "hoisynth.models.u", "hoisynth.text.t"]]


@functools.cache
def source_graph() -> dict[str, dict[str, int]]:
    """The package's graph (built once for both tests)."""
    return import_graph()


def test_no_import_cycle_between_modules() -> None:
    found = cycles(source_graph())
    assert not found, "import cycles (break each by moving the shared part down): " + "; ".join(
        " <-> ".join(c) for c in found
    )


def test_no_lower_layer_imports_a_higher_one() -> None:
    found = back_edges(source_graph())
    assert not found, "\n".join(found)


def test_the_readme_layout_names_every_top_level_part() -> None:
    """README.md's layout block lists each folder and top-level module of the package, and its
    layer diagram names each entry of :data:`LAYERS`."""
    readme = (SRC.parent / "README.md").read_text()
    start = readme.index("## Layout")
    section = readme[start : readme.index("\n## ", start + 1)]
    package = SRC / "hoisynth"
    parts = [p.name + "/" for p in package.iterdir() if p.is_dir() and not p.name.startswith("_")]
    parts += [p.name for p in package.glob("*.py") if p.name != "__init__.py"]
    missing = [p for p in sorted(parts) if p not in section]
    assert not missing, f"README.md's layout does not name {missing}; add them there"
    unnamed = [n for layer in LAYERS for n in layer if n != "hoisynth" and n not in section]
    assert not unnamed, f"README.md's layer order does not name {unnamed}"
