"""The layering of the packages, checked on every import statement of every file.

Imports inside functions and under ``TYPE_CHECKING`` count like any other: a dependency is
a dependency wherever the statement sits.

    arena     the game, the navigation task, the batched protocol, the one rollout loop
    selfplay  what makes a contextual policy            imports arena
    replays   recording and writing                     imports arena
    irl       inference with a trained policy           imports arena, selfplay
    applications (the CLIs and experiments below)       import anything; nothing imports them
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("arena", "selfplay", "replays", "irl")
ALLOWED = {
    "arena": {"arena"},
    "selfplay": {"arena", "selfplay"},
    "replays": {"arena", "replays"},
    "irl": {"arena", "selfplay", "irl"},
}

APPLICATIONS = ("arena.__main__", "selfplay.train", "selfplay.rllib_train", "replays.__main__",
                "irl.demo", "irl.infer", "irl.response.__main__", "irl.record.__main__",
                "irl.experiments")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Modules of the project that ``path`` imports anywhere in its body."""
    out: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # ``from pkg import mod`` imports the submodule pkg.mod when there is one.
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def graph() -> dict[str, set[str]]:
    mods = all_modules()
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def is_application(name: str) -> bool:
    return any(name == a or name.startswith(a + ".") for a in APPLICATIONS)


def test_every_package_imports_only_the_layers_below_it() -> None:
    wrong = [
        f"{src} imports {dst}"
        for src, deps in graph().items() if not is_application(src)
        for dst in deps if dst.split(".")[0] not in ALLOWED[src.split(".")[0]]
    ]
    assert not wrong, "layering broken:\n" + "\n".join(sorted(wrong))


def test_nothing_imports_an_application() -> None:
    wrong = [
        f"{src} imports {dst}"
        for src, deps in graph().items() for dst in deps
        if is_application(dst) and not (is_application(src) and _same_app(src, dst))
    ]
    assert not wrong, "applications are imported:\n" + "\n".join(sorted(wrong))


def _same_app(a: str, b: str) -> bool:
    """A package's own ``__init__`` or helper files of one application (irl.experiments)."""
    return a.startswith("irl.experiments") and b in ("irl.experiments",
                                                     "irl.experiments.nav_plots",
                                                     "irl.experiments.nav_amortised",
                                                     "irl.experiments.nav_airl",
                                                     "irl.experiments.tables")


def test_no_import_cycles_between_files() -> None:
    g = graph()
    cycles = [c for c in _strongly_connected(g) if len(c) > 1]
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(sorted(c)) for c in cycles)


def _strongly_connected(g: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's algorithm, iteratively (the graph is small, recursion would do too)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []
    counter = 0
    for root in g:
        if root in index:
            continue
        work = [(root, iter(sorted(g[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(g.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = set()
                while True:
                    v = stack.pop()
                    on_stack.discard(v)
                    comp.add(v)
                    if v == node:
                        break
                out.append(comp)
    return out


def test_the_checker_sees_imports_inside_functions(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from selfplay.bots import HeuristicBot\n"
                   "if False:\n    import irl.demo\n")
    found = imports_of("arena.m", src, {"selfplay.bots", "irl.demo", "irl", "selfplay"})
    assert found == {"selfplay.bots", "irl.demo"}
