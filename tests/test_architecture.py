"""Architecture tests (issue 12): who may import whom, read from the code itself.

The import graph is built statically from the AST of every module of ``trms_sim`` and
``controllers``. Every import statement counts, at module level and inside functions alike
(a function-local import is still a dependency; it only runs later), except those under
``if TYPE_CHECKING:``, which never run. A package's implicit import of its parent
(``trms_sim.sweep.results`` loading ``trms_sim/sweep/__init__.py``) is not an edge: a package
re-exporting its own submodules is not a cycle.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("trms_sim", "controllers")
# The only modules that may import rerun: the recording package (or, until it is one, the
# recording module). A prefix allows the module and everything under it.
RERUN_ALLOWED = ("trms_sim.recording",)
# Private names still imported across modules, each to be made public by its module's owner
# (then its line here goes; the test fails on any other, and on a listed one that is gone).
KNOWN_PRIVATE: set[str] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found[_module_name(path)] = path
    return found


MODULES = _modules()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


class _Imports(ast.NodeVisitor):
    """Collect (imported module, imported names, line) of one module, skipping TYPE_CHECKING."""

    def __init__(self, module: str, is_package: bool) -> None:
        self.module = module
        self.package = module if is_package else module.rpartition(".")[0]
        self.found: list[tuple[str, list[str], int]] = []

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.found.append((alias.name, [], node.lineno))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = node.module or ""
        if node.level:
            anchor = self.package.split(".")
            anchor = anchor[: len(anchor) - (node.level - 1)]
            base = ".".join([*anchor, base] if base else anchor)
        self.found.append((base, [a.name for a in node.names], node.lineno))


def _imports(module: str) -> list[tuple[str, list[str], int]]:
    path = MODULES[module]
    visitor = _Imports(module, path.name == "__init__.py")
    visitor.visit(ast.parse(path.read_text(), str(path)))
    return visitor.found


def _targets(base: str, names: list[str]) -> list[str]:
    """The project modules an import statement loads: ``from a import b`` is a.b if a module."""
    out = []
    if names:
        subs = [f"{base}.{n}" for n in names if f"{base}.{n}" in MODULES]
        if subs:
            out += subs
        if len(subs) < len(names) and base in MODULES:
            out.append(base)
    elif base in MODULES:
        out.append(base)
    return out


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for module in MODULES:
        for base, names, _ in _imports(module):
            for target in _targets(base, names):
                if target != module:
                    graph[module].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Return the strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = _pop_component(stack, on_stack, v)
            if len(comp) > 1:
                components.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph)))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return components


def _pop_component(stack: list[str], on_stack: set[str], root: str) -> list[str]:
    """Pop Tarjan's stack down to ``root``: the modules of one strongly connected component."""
    comp = []
    while True:
        w = stack.pop()
        on_stack.discard(w)
        comp.append(w)
        if w == root:
            return comp


def test_the_graph_sees_the_imports_it_must_see():
    # The checks below are only as good as the graph: it must find known edges, including a
    # function-local one, and skip the TYPE_CHECKING-only ones.
    graph = _graph()
    assert "trms_sim.sweep.results" in graph["trms_sim.sweep.execute"]
    assert "trms_sim.recording" in graph["trms_sim.experiment"] or any(
        m.startswith("trms_sim.recording.") for m in graph["trms_sim.experiment"]
    )  # `from trms_sim.recording import Recorder` inside run_experiment
    assert "trms_sim.controller" in graph["controllers.impc"]
    assert len(MODULES) > 40


def test_no_module_of_the_core_imports_a_plugin():
    bad = [
        f"{MODULES[m].relative_to(ROOT)}:{line}: imports {base}"
        for m in MODULES
        if m.split(".")[0] == "trms_sim"
        for base, _, line in _imports(m)
        if base == "controllers" or base.startswith("controllers.")
    ]
    assert not bad, "\n".join(bad)


def test_importing_every_core_module_loads_no_plugin():
    # The running truth behind the static check: import all of trms_sim, then look.
    core = sorted(
        m for m in MODULES if m.split(".")[0] == "trms_sim" and not m.endswith("__main__")
    )
    code = (
        "import importlib, sys\n"
        f"for m in {core!r}:\n"
        "    importlib.import_module(m)\n"
        "loaded = [k for k in sys.modules if k.partition('.')[0] == 'controllers']\n"
        "print(sorted(loaded))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_there_is_no_import_cycle_between_modules():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


# The plant's concerns, lowest first (issue 24): a module may import modules of its own layer
# or of a lower one, never of a higher one. The settings and identified parameters at the
# bottom; the MJCF names and the measurement, mismatch and rig model set-up on them; the rig's
# per-step physics; the linearisation; the plant that assembles them.
PLANT_LAYERS = (
    ("trms_sim.symbols", "trms_sim.errors", "trms_sim.params", "trms_sim.rig_parameters"),
    ("trms_sim.mjcf", "trms_sim.rig_config"),
    ("trms_sim.sensors", "trms_sim.mismatch", "trms_sim.rig_model"),
    ("trms_sim.rig",),
    ("trms_sim.linearization",),
    ("trms_sim.plant",),
)


def _layering_violations(
    graph: dict[str, set[str]], layers: tuple[tuple[str, ...], ...]
) -> list[str]:
    level = {m: i for i, layer in enumerate(layers) for m in layer}
    return sorted(
        f"{m} (layer {level[m]}) imports {t} (layer {level[t]})"
        for m in level
        for t in graph.get(m, ())
        if t in level and level[t] > level[m]
    )


def test_the_plants_modules_import_downwards_only():
    graph = _graph()
    missing = [m for layer in PLANT_LAYERS for m in layer if m not in MODULES]
    assert not missing, f"PLANT_LAYERS names modules that do not exist: {missing}"
    bad = _layering_violations(graph, PLANT_LAYERS)
    assert not bad, "\n".join(bad)


def test_a_layering_violation_would_be_found():
    graph = {"low": {"high"}, "high": {"low"}, "other": {"high"}}
    assert _layering_violations(graph, (("low",), ("high",))) == [
        "low (layer 0) imports high (layer 1)"
    ]


def _reaches(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += graph.get(m, set())
    return seen


@pytest.mark.parametrize("module", ["trms_sim.rig_config", "trms_sim.rig_parameters"])
def test_the_rigs_settings_and_parameters_load_no_physics(module):
    # The experiment schema validates [plant.rig] without MuJoCo: the settings module and all it
    # imports of the project import neither mujoco nor the rig's physics.
    reached = _reaches(_graph(), module)
    assert "trms_sim.rig" not in reached and "trms_sim.plant" not in reached, sorted(reached)
    heavy = [
        f"{m}: {base}"
        for m in sorted(reached)
        for base, _, _ in _imports(m)
        if base.partition(".")[0] == "mujoco"
    ]
    assert not heavy, heavy


def test_a_cycle_would_be_found():
    # The cycle finder itself, on a graph with a known cycle and a known tail.
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def _private_uses(module: str) -> list[str]:
    """``from project.module import _name`` and ``project_module._name`` in one module."""
    return _private_imports(module) + _private_attributes(module)


def _private_imports(module: str) -> list[str]:
    """``from project.module import _name`` (a private name, not a private module)."""
    path = MODULES[module]
    bad = []
    for base, names, line in _imports(module):
        for n in names:
            private = n.startswith("_") and not n.startswith("__")
            if private and _targets(base, [n]) != [] and f"{base}.{n}" not in MODULES:
                if base in MODULES and base != module:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: imports {base}.{n}")
    return bad


def _module_aliases(tree: ast.AST) -> dict[str, str]:
    """Return the local names bound to project modules by the import statements of ``tree``."""
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in MODULES:
                    aliases[a.asname or a.name.split(".")[0]] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in MODULES:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    return aliases


def _private_attributes(module: str) -> list[str]:
    """``project_module._name`` read through a module alias of another project module."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    aliases = _module_aliases(tree)
    return [
        f"{path.relative_to(ROOT)}:{node.lineno}: uses {aliases[node.value.id]}.{node.attr}"
        for node in ast.walk(tree)
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and aliases[node.value.id] != module
        )
    ]


def test_no_private_name_is_imported_across_modules():
    found = [line for m in MODULES for line in _private_uses(m)]
    # Compared without the line number, which moves with every edit of the file.
    keyed = {f"{f.split(':')[0]}: {f.split(': ', 1)[1]}" for f in found}
    bad = sorted(keyed - KNOWN_PRIVATE)
    assert not bad, "\n".join(bad)
    assert not KNOWN_PRIVATE - keyed, f"fixed, remove from KNOWN_PRIVATE: {KNOWN_PRIVATE - keyed}"


@pytest.mark.parametrize("allowed", [RERUN_ALLOWED])
def test_only_the_recording_package_imports_rerun(allowed):
    def ok(module: str) -> bool:
        return any(module == a or module.startswith(a + ".") for a in allowed)

    importers = sorted(
        m
        for m in MODULES
        for base, _, _ in _imports(m)
        if base == "rerun" or base.startswith("rerun.")
    )
    assert importers, "no module imports rerun: the check would pass vacuously"
    bad = [m for m in importers if not ok(m)]
    assert not bad, f"rerun imported outside {allowed}: {bad}"


def test_trms_version_loads_none_of_the_simulation_stack():
    # `trms --version` and `trms --help` must stay fast (issue 17): the command modules import
    # their heavy dependencies inside the commands. The time itself is measured in benchmarks.
    heavy = ("numpy", "scipy", "pydantic", "matplotlib", "rerun", "dask", "mujoco", "pyarrow")
    code = (
        "import sys\n"
        "from trms_sim.cli import app\n"
        "try:\n"
        "    app(['--version'])\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
    assert out.stdout.startswith("trms-sim ")


def test_the_console_scripts_version_imports_neither_typer_nor_rich():
    # The console script's entry answers `trms --version` before the typer app exists: only
    # trms_sim's own package and the standard library load. It prints the app's own line.
    code = (
        "import sys\n"
        "from trms_sim.console import main\n"
        "main(['--version'])\n"
        "print(sorted(m for m in ('typer', 'rich', 'click', 'numpy') if m in sys.modules))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, check=True
    )
    first, last = out.stdout.strip().splitlines()
    assert last == "[]", out.stdout
    from typer.testing import CliRunner

    from trms_sim.cli import app

    assert first == CliRunner().invoke(app, ["--version"]).output.strip()


def test_no_module_but_the_plant_reads_a_plants_private_fields():
    # The loop and the env read the plant's live views through its public PlantBuffers
    # (issue 12): an attribute like `plant._qpos` read elsewhere would tie them to its insides.
    import re

    private = re.compile(r"\bplant\._[a-z]\w*")
    files = [
        p
        for d in ("trms_sim", "controllers", "benchmarks", "tools")
        for p in (ROOT / d).rglob("*.py")
        if p != ROOT / "trms_sim" / "plant.py"
    ]
    assert len(files) > 50, "the scan found too few files to mean anything"
    hits = [
        f"{p.relative_to(ROOT)}:{i}: {m.group(0)}"
        for p in files
        for i, line in enumerate(p.read_text().splitlines(), 1)
        for m in private.finditer(line)
    ]
    assert not hits, hits


# The functions over 80 lines that predate the rule (issue 24: 22 of them then), each with why it
# is still here; the list may only shrink: an entry that is no longer long must be removed.
_LONG_OLD_FUNCTIONS = {
    "trms_sim/cli/tune.py:tune": "the tune command's options and their checks; to split",
    "trms_sim/tune/search.py:run_tune": "the study's set-up, trial loop and outputs; to split",
}

_SCANNED = ("trms_sim", "controllers", "tools", "benchmarks")


def _long_functions() -> tuple[set[str], int]:
    """Return the functions over 80 lines in the scanned packages, and how many were scanned."""
    import ast

    long, scanned = set(), 0
    for d in _SCANNED:
        for p in sorted((ROOT / d).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    scanned += 1
                    assert node.end_lineno is not None
                    if node.end_lineno - node.lineno + 1 > 80:
                        long.add(f"{p.relative_to(ROOT)}:{node.name}")
    return long, scanned


def test_no_function_of_the_package_is_over_80_lines_but_the_listed_old_ones():
    long, scanned = _long_functions()
    assert scanned > 1000, "the scan found too few functions to mean anything"
    assert long <= set(_LONG_OLD_FUNCTIONS), (
        f"new functions over 80 lines: {sorted(long - set(_LONG_OLD_FUNCTIONS))}"
    )


def test_the_list_of_old_long_functions_only_shrinks():
    long, _ = _long_functions()
    gone = sorted(set(_LONG_OLD_FUNCTIONS) - long)
    assert not gone, f"split or removed, so take them off _LONG_OLD_FUNCTIONS: {gone}"
