"""The package layout is the architecture: no import cycle between zjhvo's packages and
top-level modules (``conversion`` above ``sources`` above ``poses``, the calibration reader
above ``layout``, ...), counting imports inside functions too."""

from __future__ import annotations

import ast
from pathlib import Path

import zjhvo

PKG = Path(zjhvo.__file__).resolve().parent


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _unit(module: str) -> str | None:
    """The package or top-level module of zjhvo a dotted module name belongs to (``None``:
    not zjhvo's, the package itself, or a private helper module such as ``_lazy``)."""
    parts = module.split(".")
    if parts[0] != "zjhvo" or len(parts) < 2 or parts[1].startswith("_"):
        return None
    if not ((PKG / parts[1]).is_dir() or (PKG / f"{parts[1]}.py").is_file()):
        return None
    return parts[1]


def _imports(path: Path) -> set[str]:
    """The modules a file imports anywhere in it (relative imports resolved)."""
    mod = _module_of(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
            out |= {f"{name}.{a.name}" for a in node.names}
    return out


def unit_graph() -> dict[str, set[str]]:
    """Package or top-level module -> those it imports."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PKG.rglob("*.py")):
        if path == PKG / "__init__.py":
            continue  # the package's lazy front door names everything
        src = _unit(_module_of(path))
        if src is None:
            continue
        for name in _imports(path):
            dst = _unit(name)
            if dst is not None and dst != src:
                graph.setdefault(src, set()).add(dst)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of two or more nodes (each holds a cycle)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_packages():
    graph = unit_graph()
    assert {"sources", "conversion", "layout", "calibration", "poses"} <= set(graph)
    assert cycles(graph) == []


def test_the_layers_of_the_conversion_path_point_one_way():
    graph = unit_graph()
    assert "poses" in graph["sources"] and "sources" in graph["conversion"]
    assert "conversion" not in graph["sources"] and "sources" not in graph.get("poses", set())
    assert "layout" in graph["calibration"] and "calibration" not in graph["layout"]


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_only_the_ray_modules_import_ray():
    """Ray is an extra: only ``zjhvo.cluster`` imports it (the others through its
    ``import_ray``, which says how to install it)."""
    users = {
        _module_of(p)
        for p in PKG.rglob("*.py")
        if any(n == "ray" or n.startswith("ray.") for n in _imports(p))
    }
    assert users == {"zjhvo.cluster"}
