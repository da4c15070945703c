"""The tree shows the architecture (docs/architecture.md): packages by layer, imports that only go
down (inside functions too), no circles, nothing private imported across modules, files and
packages of a readable size."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
# lowest first; a module may import its own package and the layers below it
LAYERS = {"common": 0, "memory": 1, "agents": 2, "envs": 2, "integrations": 3, "training": 4,
          "experiments": 5, "plots": 6, "cli": 7}  # fmt: skip
MAX_LINES, MAX_MODULES = 400, 12


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted((SRC / "mapreplay").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def imports(path: Path) -> list[tuple[str, list[str], int]]:
    """Every ``mapreplay`` import of a module, wherever it stands (functions, TYPE_CHECKING
    blocks): ``(module, names, line)``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mapreplay":
            out.append((node.module, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((a.name, [], node.lineno) for a in node.names if a.name.split(".")[0] == "mapreplay")
    return out


def layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def resolve(target: str, names: list[str], mods: dict[str, Path]) -> list[str]:
    """The modules an import loads: ``from pkg import mod`` names a module, else the module."""
    found = [f"{target}.{n}" for n in names if f"{target}.{n}" in mods]
    return found or [target]


def test_every_import_goes_down_and_cli_alone_imports_every_layer():
    mods = modules()
    up, reach = [], defaultdict(set)
    for mod, path in mods.items():
        own = layer(mod)
        for target, names, line in imports(path):
            for t in resolve(target, names, mods):
                theirs = layer(t)
                if own is None or theirs is None:
                    continue
                reach[mod.split(".")[1]].add(t.split(".")[1])
                if theirs > own or (theirs == own and t.split(".")[1] != mod.split(".")[1]):
                    up.append(f"{mod}:{line} imports {t}")
    assert up == []
    everyone = set(LAYERS) - {"cli"}
    # cli reaches every package (through the ones it imports); no other package imports all the others
    closure, todo = set(), ["cli"]
    while todo:
        for q in reach[todo.pop()] - closure:
            closure.add(q)
            todo.append(q)
    assert closure >= everyone
    assert [p for p, r in reach.items() if p != "cli" and r >= everyone - {p}] == []
    assert all("cli" not in r for p, r in reach.items() if p != "cli")


def test_no_circles():
    mods = modules()
    graph = {m: {t for target, names, _ in imports(p) for t in resolve(target, names, mods)
                 if t in mods and t != m} for m, p in mods.items()}  # fmt: skip
    # packages import their own __init__ implicitly; an __init__ importing its modules is not a circle
    for m in graph:
        graph[m] = {t for t in graph[m] if not m.startswith(t + ".")}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t) :] + [t] if t in stack else [m, t])
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_no_private_name_is_imported_from_another_module():
    bad = [f"{m}:{line} imports {n} from {t}" for m, p in modules().items() for t, names, line in imports(p)
           for n in names if n.startswith("_") and n != "__version__"]  # fmt: skip
    assert bad == []


def test_files_and_packages_stay_small():
    mods = modules()
    long = {m: n for m, p in mods.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}
    per_package = defaultdict(int)
    for p in mods.values():
        if p.name != "__init__.py":
            per_package[str(p.parent.relative_to(SRC))] += 1
    assert {k: v for k, v in per_package.items() if v > MAX_MODULES} == {}


# ---------------------------------------------------------------------------------------------
# the public API is unchanged by the move


def test_every_public_name_and_old_path_still_imports():
    import importlib
    import warnings

    import mapreplay
    from mapreplay.common.moved import MOVED

    for name in mapreplay.__all__:
        assert getattr(mapreplay, name) is not None
    for old, new in MOVED.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(old)
        assert module is importlib.import_module(new)
        # a path imported once warns once, when it is first imported (later imports find it in sys.modules)
        assert all(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)


def test_an_old_path_warns_with_the_new_one(tmp_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-W", "always::DeprecationWarning", "-c",
                          "import mapreplay.train as t; print(t.__name__)"],
                         capture_output=True, text=True, check=True)  # fmt: skip
    assert out.stdout == "mapreplay.training.loop\n"
    assert "mapreplay.train moved to mapreplay.training.loop" in out.stderr


def test_every_import_path_the_docs_show_imports():
    import importlib
    import re
    import warnings

    root = Path(__file__).resolve().parents[1]
    texts = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    paths = set()
    for f in texts:
        for m in re.finditer(r"from (mapreplay(?:\.\w+)*) import ([\w, ]+)", f.read_text()):
            paths.add((m.group(1), tuple(n.strip() for n in m.group(2).split(",") if n.strip())))
        for m in re.finditer(r"\bimport (mapreplay(?:\.\w+)*)", f.read_text()):
            paths.add((m.group(1), ()))
    assert paths, "the docs show no import"
    failed = []
    for module, names in sorted(paths):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                mod = importlib.import_module(module)
            missing = [n for n in names if not hasattr(mod, n)]
            if missing:
                failed.append(f"{module}: {missing}")
        except ImportError as exc:  # (the extras are installed by make test, sb3 and torchrl too)
            failed.append(f"{module}: {exc}")
    assert failed == []
