"""The packages depend one way: no cycle between packages of `controller`, nothing of the product imports
`server` but `server` itself (the controller and sessions run without the dashboard).

Imports are read from the source (the module level and inside functions alike), so a hidden import
counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """Absolute names of the modules ``path`` imports (relative imports resolved)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    package = parts[:-1]   # of a module and of a package's __init__ alike
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                out.add(".".join([*base, *([node.module] if node.module else [])]))
            elif node.module:
                out.add(node.module)
    return out


def _package_of(module: str, depth: int) -> str:
    return ".".join(module.split(".")[:depth])


def _edges(top: str, depth: int) -> dict[tuple[str, str], list[str]]:
    """(importing package, imported package) at ``depth`` -> the files that make the edge."""
    edges: dict[tuple[str, str], list[str]] = {}
    for f in sorted((ROOT / top).rglob("*.py")):
        mod = ".".join(f.relative_to(ROOT).with_suffix("").parts)
        src = _package_of(mod, depth)
        for imp in _imports(f):
            dst = _package_of(imp, depth)
            if imp.startswith(top + ".") and dst != src and len(imp.split(".")) >= depth:
                edges.setdefault((src, dst), []).append(str(f.relative_to(ROOT)))
    return edges


def test_no_cycle_between_the_controllers_packages():
    edges = _edges("controller", 2)
    cycles = [(a, b, sorted(set(edges[(a, b)])), sorted(set(edges[(b, a)]))) for (a, b) in edges
              if (b, a) in edges and a < b]
    assert cycles == [], "\n".join(f"{a} <-> {b}: {fa} import {b}; {fb} import {a}" for a, b, fa, fb in cycles)


def test_nothing_but_the_server_imports_the_server():
    found = [f"{f.relative_to(ROOT)} imports {imp}" for top in ("controller", "sessions", "web")
             for f in sorted((ROOT / top).rglob("*.py")) for imp in _imports(f)
             if imp == "server" or imp.startswith("server.")]
    assert found == [], "\n".join(found)
