"""The layout of SPEC §11 stays as built: dependencies point one way,
console → training / ground / identify → recording → control → plant, with tools/ on top
and the `trep` command above everything, and no circle of imports anywhere, inside a
room too.  Every import counts, the lazy ones inside functions and the type checker's
too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SERVER = Path(__file__).resolve().parent.parent / "server"

# Rank of each room; a module may import its own rank or lower.  The shared
# vocabulary at the top of server/ (signals, errors, the input file...) is rank 0
# and imports nothing of the rooms; cli.py is the command, above everything.
RANK = {"shared": 0, "plant": 1, "control": 2, "recording": 3, "training": 4, "ground": 4,
        "identify": 4, "render": 4, "jobs": 4, "console": 5, "tools": 6, "cli": 7}  # fmt: skip
MAX_TOP_LEVEL = 8


def room(module: str) -> str:
    """'server.control.sc' -> 'control'; 'server.signals' -> 'shared'."""
    parts = module.split(".")
    if parts[0] != "server" or len(parts) == 1:
        return "shared"
    if parts[1] == "cli":
        return "cli"
    return parts[1] if parts[1] in RANK else "shared"


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, imported module) for every import of a server module in the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = module_name(path, root).rsplit(".", 1)[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("server")]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base]) if base else ".".join(up)
            if base.startswith("server"):
                # `from server import x` / `from server.console import auth` name modules
                found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
                found.append((node.lineno, base))
    return found


def violations(root: Path = SERVER) -> list[str]:
    """One line per import (file, line, the room it wrongly reaches)."""
    bad: dict[tuple[str, int, str], str] = {}
    for path in sorted(root.rglob("*.py")):
        here = room(module_name(path, root))
        where = path.relative_to(root.parent)
        for line, target in imports_of(path, root):
            there = room(target)
            if (here == "shared" and there != "shared") or RANK[there] > RANK[here]:
                bad.setdefault(
                    (str(where), line, there), f"{where}:{line}: {here} imports {target}"
                )
    return list(bad.values())


def test_dependencies_point_one_way():
    assert violations() == []


def circles(root: Path = SERVER) -> list[list[str]]:
    """Every set of modules that import each other in a loop (Tarjan's strongly
    connected components of the import graph), each sorted."""
    modules = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for m, path in modules.items():
        for _, target in imports_of(path, root):
            # `from server.x import name` names a module or a name in one: the module
            t = target if target in modules else target.rsplit(".", 1)[0]
            if t in modules and t != m and not m.startswith(t + "."):
                graph[m].add(t)  # (a package's own __init__ is not a circle with it)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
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
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_circle_of_imports_anywhere():
    assert circles() == [], "hand the caller's state in (a protocol, a callback) instead"


def test_the_circle_rule_catches_a_loop_inside_a_room(tmp_path):
    root = tmp_path / "server"
    (root / "ground").mkdir(parents=True)
    (root / "ground" / "a.py").write_text("from server.ground.b import x\n")
    (root / "ground" / "b.py").write_text("def f():\n    from server.ground import a\n")
    (root / "ground" / "c.py").write_text("from server.ground.a import y\n")
    assert circles(root) == [["server.ground.a", "server.ground.b"]]


def test_the_console_is_the_web_process_and_the_ground_never_imports_it():
    ground = [v for v in violations() if v.startswith("server/ground")]
    assert ground == []
    for name in ("link", "twin", "predict", "phantom", "plan", "training"):
        assert not (SERVER / "console" / f"{name}.py").exists(), f"console/{name}.py is back"


MAX_LINES = 450  # past this a module does too many things to read as one


def test_no_module_is_over_450_lines():
    long = {str(p.relative_to(SERVER)): n for p in SERVER.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}  # fmt: skip
    assert long == {}, f"split these by what they do: {long}"


def test_the_pages_modules_are_one_per_panel_and_none_over_450_lines():
    """SPEC §11: the page's JavaScript is one module per panel, none over 450 lines, and
    main.js only wires them (it defines no panel: each panel's module has its class or
    its functions, and main.js imports them)."""
    web = SERVER.parent / "web" / "js"
    lines = {p.name: len(p.read_text().splitlines()) for p in web.glob("*.js")}
    long = {name: n for name, n in lines.items() if n > MAX_LINES}
    assert long == {}, f"split these by panel: {long}"
    main = (web / "main.js").read_text()
    for panel in ("modes", "alerts", "charts", "status", "view", "link", "plan", "recordings",
                  "training", "calibration"):  # fmt: skip
        assert f'from "./{panel}.js"' in main, panel
    assert "function showModes" not in main and "function alertsFor" not in main


def test_few_modules_at_the_top_level():
    top = sorted(p.name for p in SERVER.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL, top


@pytest.mark.parametrize(
    ("here", "source", "why"),
    [
        ("plant/bad.py", "from server.control.model import HOME\n", "plant imports"),
        ("control/bad.py", "def f():\n    from server.console import state\n", "control imports"),
        ("recording/bad.py", "import server.tools.replay\n", "recording imports"),
        ("signals2.py", "from server.plant.base import HOME\n", "shared imports"),
        ("plant/sub/bad.py", "from ...control import sc\n", "plant imports"),
    ],
)
def test_the_rule_catches_a_wrong_direction(tmp_path, here, source, why):
    root = tmp_path / "server"
    path = root / here
    path.parent.mkdir(parents=True)
    path.write_text(source)
    found = violations(root)
    assert len(found) == 1 and why in found[0], found
