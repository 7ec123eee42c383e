"""Data flows one way (docs/index.md): no import circle among sgdisc's modules, function-level
imports included (the pipeline <-> detect_map and plan <-> pipeline circles of issue 13 stay gone)."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "sgdisc"


def _graph():
    mods = {}
    for p in ROOT.rglob("*.py"):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    graph = {}
    for name, p in mods.items():
        pkg = name.split(".") if p.name == "__init__.py" else name.split(".")[:-1]
        edges = set()
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Import):
                edges |= {a.name for a in n.names}
            elif isinstance(n, ast.ImportFrom):
                base = ".".join((pkg[:len(pkg) - n.level + 1] if n.level else []) + ([n.module] if n.module else []))
                subs = {f"{base}.{a.name}" for a in n.names} & set(mods)
                edges |= subs if len(subs) == len(n.names) else subs | {base}
        graph[name] = (edges & set(mods)) - {name}
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    g = _graph()
    assert "sgdisc.pipeline" in g and "sgdisc.detect_map" in g["sgdisc.detect_scan"]
    assert _cycles(g) == []


def test_the_finder_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
