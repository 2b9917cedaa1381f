"""The floors of the house: ``sag`` (contracts and machinery) below the roles (actors, replay,
learner, labeler), the tools (``lab``) above them. An AST walk over every module, imports
inside functions included: ``sag`` imports no role or tool, no role imports another role or a
tool, and no import circle exists between modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOOR = {"sag": 0, "actors": 1, "replay": 1, "learner": 1, "labeler": 1, "lab": 2}


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every package of :data:`FLOOR` under ``root``."""
    out = {}
    for top in FLOOR:
        for path in sorted((root / top).rglob("*.py")) if (root / top).is_dir() else []:
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports anywhere in its file."""
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # import a.b.c of a package a.b: the deepest module known
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def violations(root: Path) -> list[str]:
    """Every floor rule broken and every circle, as readable lines (empty: the house stands)."""
    known = modules(root)
    graph = {m: imports(m, p, known) for m, p in known.items()}
    bad = []
    for m, deps in sorted(graph.items()):
        top = m.split(".")[0]
        for d in sorted(deps):
            dtop = d.split(".")[0]
            if top == dtop:
                continue
            if FLOOR[dtop] > FLOOR[top] or (FLOOR[top] == 1 and FLOOR[dtop] == 1):
                bad.append(f"{m} imports {d}")
    bad += [f"import circle: {' -> '.join(c)}" for c in cycles(graph)]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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


def test_the_project_keeps_its_floors():
    assert violations(ROOT) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


BASE = {
    "sag/__init__.py": "",
    "sag/types.py": "X = 1\n",
    "actors/__init__.py": "",
    "actors/main.py": "from sag.types import X\n",
    "learner/__init__.py": "",
    "learner/main.py": "import sag.types\n",
    "lab/__init__.py": "",
    "lab/tool.py": "from actors.main import X\nfrom learner import main\n",
}


def test_a_clean_tree_passes(tmp_path):
    assert violations(_tree(tmp_path, BASE)) == []


@pytest.mark.parametrize(
    "rel,text,expect",
    [
        ("sag/types.py", "def f():\n    from lab.tool import X\n", "sag.types imports lab.tool"),
        ("sag/types.py", "def f():\n    import actors.main\n", "sag.types imports actors.main"),
        ("learner/main.py", "from actors import main\n", "learner.main imports actors.main"),
        ("actors/main.py", "from lab import tool\n", "actors.main imports lab.tool"),
        ("actors/other.py", "from . import main\n", "import circle: actors.main -> actors.other"),
    ],
)
def test_a_planted_import_fails(tmp_path, rel, text, expect):
    files = dict(BASE)
    files[rel] = text
    if expect.startswith("import circle"):
        files["actors/main.py"] = "def f():\n    from actors import other\n"
    assert expect in violations(_tree(tmp_path, files))
