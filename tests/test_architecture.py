"""The tree shows the architecture: no import cycles, pure layers that open no files,
backends reached through their declared contract (never probed)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "datafactory"


def _module(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every datafactory module ``path`` imports, at module level or inside a function,
    except under ``if TYPE_CHECKING:`` (never executed)."""
    tree = ast.parse(path.read_text())
    here = _module(path)
    pkg = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(
                        pkg.split(".")[: len(pkg.split(".")) - child.level + 1]
                        + ([base] if base else [])
                    )
                for a in child.names:  # ``from pkg import module`` imports the module
                    out.add(f"{base}.{a.name}" if _exists(f"{base}.{a.name}") else base)
            visit(child)

    visit(tree)
    return {m for m in out if m.split(".")[0] == "datafactory" and m != here}


def _exists(mod: str) -> bool:
    p = PKG.parent.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _graph() -> dict[str, set[str]]:
    files = sorted(PKG.rglob("*.py"))
    mods = {_module(f): f for f in files}
    return {m: {i for i in _imports(f) if i in mods} for m, f in mods.items()}


def test_no_import_cycles_anywhere_in_the_package():
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []

    def strong(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            strong(v)
    assert not cycles, cycles
    assert (
        len(graph) > 40 and "datafactory.labels" in graph["datafactory.pipeline"]
    )  # the walk saw the package


@pytest.mark.parametrize("layer", ["labels", "audits"])
def test_pure_layers_import_neither_zarr_nor_io(layer):
    for f in sorted((PKG / layer).rglob("*.py")):
        tree = ast.parse(f.read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        bad = [
            n
            for n in names
            if n.split(".")[0] in ("zarr", "dask", "distributed")
            or n.startswith("datafactory.io")
            or n.startswith("datafactory.executor")
        ]
        assert not bad, (f.name, bad)
        assert "open(" not in f.read_text().replace("make_overlay(", ""), f.name


def test_no_backend_is_probed():
    """Callers use the declared Renderer contract: no hasattr anywhere; getattr only reads
    a class off the module the backend registry names, and the manifest's own fields."""
    allowed = {
        ("config/registry.py", "getattr(importlib.import_module(module), attr)"),  # a spec
        ("manifest.py", "getattr(self, key)"),
        ("config/scenes.py", "getattr(self, key)"),
    }
    found = set()
    for f in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id in ("hasattr", "getattr")
            ):
                found.add((str(f.relative_to(PKG)), ast.unparse(node)))
    assert found <= allowed, found - allowed


def test_the_recorded_spawn_keys_regenerate_the_shards_generators():
    import numpy as np

    from datafactory.manifest import parse_manifest
    from datafactory.pipeline import spawn_keys
    from datafactory.seeding import Stage, rng_for

    man = parse_manifest({"run": {"seed": 11}})
    keys = spawn_keys(man, shard_id=5, scene_id=1)
    for name, stage, unit in (("poses", Stage.POSES, 5), ("scene", Stage.SCENE, 1)):
        a = np.random.default_rng(np.random.SeedSequence(11, spawn_key=tuple(keys[name]))).random(4)
        np.testing.assert_array_equal(a, rng_for(11, stage, unit).random(4))
    imported = parse_manifest({"scenes": {"files": ["a.ply"]}})
    assert set(spawn_keys(imported, 0, 0)) == {"poses"}


LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "types",
        "errors",
        "version",
        "seeding",
        "camera",
        "config",
        "tomlpos",
        "posefile",
        "manifest",
        "progress",
    ),
    ("io", "scenes", "render", "executor", "reporting"),
    ("stages",),
    ("labels", "audits"),
    (
        "pipeline",
        "run",
        "verify",
        "report",
        "flights",
        "train",
        "env",
        "export",
        "benchmarks",
        "testing",  # the test oracles: the tests and the benchmarks check the code against it
    ),
    ("viewer",),  # datafactory view: reads a finished run, logs it to rerun
    ("experiments",),  # datafactory experiment: runs the commands of a recipe, reads their files
    ("cli", "datafactory"),
)
"""The packages (and top-level modules) of ``datafactory`` from the bottom up (STYLE.md,
"Seams"): a package imports only from its own layer or below."""

KNOWN_UPWARD: set[tuple[str, str]] = set()
"""Edges that still point up (an open item each, listed so that no new one can join them
unnoticed): none left; the manifest owns every section's model through ``config``."""


def _package(mod: str) -> str:
    parts = mod.split(".")
    return "datafactory" if len(parts) == 1 else parts[1]


def test_packages_import_only_their_own_layer_or_below():
    layer = {p: i for i, names in enumerate(LAYERS) for p in names}
    up = set()
    for mod, deps in _graph().items():
        a = _package(mod)
        assert a in layer, f"{a}: a package no layer names (add it to LAYERS)"
        for dep in deps:
            b = _package(dep)
            assert b in layer, f"{b}: a package no layer names (add it to LAYERS)"
            if layer[b] > layer[a]:
                up.add((a, b, mod, dep))
    new = sorted(u for u in up if (u[0], u[1]) not in KNOWN_UPWARD)
    assert not new, "imports that point up a layer: " + "; ".join(f"{m} -> {d}" for *_, m, d in new)


def test_no_import_cycles_between_packages():
    edges: dict[str, set[str]] = {}
    for mod, deps in _graph().items():
        a = _package(mod)
        edges.setdefault(a, set()).update(_package(d) for d in deps if _package(d) != a)
    known = {frozenset(e) for e in KNOWN_UPWARD}
    cycles = sorted(
        (a, b)
        for a, bs in edges.items()
        for b in bs
        if a < b and a in edges.get(b, set()) and frozenset((a, b)) not in known
    )
    assert not cycles, f"package pairs that import each other: {cycles}"


TESTING = "datafactory.testing"
"""The one module of test oracles (``*_reference``, ``*_naive``) the package ships."""


def _oracle_names(tree: ast.AST) -> list[str]:
    return [
        n.name
        for n in ast.walk(tree)
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
        and (n.name.endswith("_reference") or n.name.endswith("_naive"))
    ]


def test_reference_implementations_live_in_the_testing_module_only():
    """No ``def *_reference`` / ``*_naive`` (function or method) ships outside
    :mod:`datafactory.testing`, and nothing that ships imports it but the benchmarks."""
    found = {}
    for f in sorted(PKG.rglob("*.py")):
        if _module(f).startswith(TESTING):
            continue
        names = _oracle_names(ast.parse(f.read_text()))
        if names:
            found[str(f.relative_to(PKG))] = names
    assert not found, f"move these to {TESTING}.reference (or tests/): {found}"
    importers = {
        mod
        for mod, deps in _graph().items()
        if not mod.startswith(TESTING) and any(d.startswith(TESTING) for d in deps)
    }
    assert {_package(m) for m in importers} <= {"benchmarks"}, importers
    assert _oracle_names(ast.parse((PKG / "testing" / "reference.py").read_text()))  # it saw them
