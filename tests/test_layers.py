"""The layer rule of the package, read from the source with ``ast``.

``world`` <- ``agents`` <- ``runfmt`` <- ``train`` / ``evaluate`` <- ``controller`` / ``bench`` /
``viz`` <- ``reproduce`` <- ``cli``: a module may import only from its own layer or the layers
below. ``runfmt`` is the on-disk run format (configs, presets, checkpoints) that ``train``
writes and ``evaluate``, ``export`` and ``reproduce`` read. ``controller`` is the experts'
controller pipeline (train, calibrate, report); its task env and policy stay in ``world`` and
``agents``. Within a layer the order below fixes the direction (``reproduce`` draws with
``viz``), so there are no import cycles between packages either.
Inside ``darl.reproduce`` the modules' own import graph is checked for cycles as well.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "darl"

#: package -> rank; an import may only go to a rank <= the importer's.
RANKS = {
    "darl": 0,  # darl/__init__.py, darl.config, darl.files: plain helpers
    "darl.config": 0,
    "darl.files": 0,
    "darl.world": 1,
    "darl.agents": 2,
    "darl.runfmt": 2.5,  # the run format: configs, presets, sections, checkpoints
    "darl.train": 3.0,
    "darl.evaluate": 3.1,
    "darl.envs": 3.2,  # Gymnasium / PettingZoo adapters
    "darl.controller": 4.0,  # c()'s pipeline: trains with darl.train, calibrates with evaluate
    "darl.viz": 4.0,
    "darl.bench": 4.0,
    "darl.export": 4.0,  # ONNX export: reads runs through darl.evaluate.loaders
    "darl.reproduce": 4.1,
    "darl.cli": 5,
}
#: the package's ``__init__`` registers the Gymnasium ids on ``import darl`` (string entry
#: points: nothing above ``world`` is imported until an env is made)
ALLOWED = {("darl", "darl.envs")}  # `from darl.envs import registration`


def _rank(module: str) -> float:
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in RANKS:
            return RANKS[name]
    raise KeyError(module)


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _from_name(node: ast.ImportFrom, package: str) -> str:
    """The module a ``from ... import`` names, relative imports resolved against ``package``."""
    if not node.level:
        return node.module or ""
    base = package.split(".")[: len(package.split(".")) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path, module: str):
    """(imported module, line) for every ``import darl...`` / ``from darl... import`` in the file,
    function-level imports included; relative imports resolved against ``module``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "darl":
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            name = _from_name(node, package)
            if name.split(".")[0] == "darl":
                yield name, node.lineno
        elif isinstance(node, ast.Call):
            func = node.func
            called = getattr(func, "attr", getattr(func, "id", ""))
            if called in ("import_module", "spec_from_file_location") and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and str(arg.value).startswith("darl"):
                    yield f"importlib:{arg.value}", node.lineno


FILES = sorted(SRC.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in FILES:
        _rank(_module_name(path))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_import_reaches_up(path):
    module = _module_name(path)
    own = _rank(module)
    bad = []
    for name, line in _imports(path, module):
        if name.startswith("importlib:"):
            bad.append(f"line {line}: importlib loads the package's own {name[10:]}")
        elif _rank(name) > own and (module, name) not in ALLOWED:
            bad.append(f"line {line}: {module} (rank {own}) imports {name} (rank {_rank(name)})")
    assert not bad, "\n".join(bad)


def test_the_rule_catches_an_upward_import(tmp_path):
    """The checker itself: upward imports and importlib loading are all found."""
    path = tmp_path / "probe.py"
    path.write_text(
        "from darl.train.config import load_config\n"
        "def f():\n"
        "    import darl.cli\n"
        "    importlib.import_module('darl.viz.render')\n"
        "from darl.world import stage2\n"
    )
    found = sorted(name for name, _ in _imports(path, "darl.agents.probe"))
    assert found == ["darl.cli", "darl.train.config", "darl.world", "importlib:darl.viz.render"]
    own = _rank("darl.agents.probe")
    upward = [n for n in found if not n.startswith("importlib:") and _rank(n) > own]
    assert upward == ["darl.cli", "darl.train.config"]


#: the darl.train modules that evaluate, export and reproduce may import: reproduce runs the
#: trainers
READERS_OF_TRAIN = {
    ("darl.reproduce.batch", "darl.train.stage1"),
    ("darl.reproduce.batch", "darl.train.stage2"),
    ("darl.reproduce.onejob", "darl.train.stage1"),
    ("darl.reproduce.onejob", "darl.train.stage2"),
}


def test_readers_of_runs_import_the_run_format_not_train():
    """``evaluate``, ``export`` and ``reproduce`` read configs, presets and checkpoints from
    ``darl.runfmt``; of ``darl.train`` they import only the trainers (:data:`READERS_OF_TRAIN`)."""
    found = set()
    for path in FILES:
        module = _module_name(path)
        if module.split(".")[1:2] not in (["evaluate"], ["export"], ["reproduce"]):
            continue
        for name in _module_edges(path, module):
            if name == "darl.train" or name.startswith("darl.train."):
                found.add((module, name))
    assert found <= READERS_OF_TRAIN, sorted(found - READERS_OF_TRAIN)


@pytest.mark.parametrize(
    "name", ["config", "sections", "stage2_config", "checkpoint", "arrayfile", "durable"]
)
def test_the_old_train_paths_still_import(name):
    """``darl.train.<name>`` (before the run format had its own package) re-exports
    ``darl.runfmt.<name>``: the same objects, not copies."""
    import importlib

    old = importlib.import_module(f"darl.train.{name}")
    new = importlib.import_module(f"darl.runfmt.{name}")
    public = {k for k in vars(new) if not k.startswith("_")}
    assert public <= set(vars(old))
    assert all(getattr(old, k) is getattr(new, k) for k in public)


@pytest.mark.parametrize(
    "old, new",
    [
        ("stage2_trainer", "trainer"),
        ("stage2_policies", "policies"),
        ("stage2_eval", "evaluation"),
        ("stage2_aids", "aids"),
    ],
)
def test_the_old_stage2_paths_still_import(old, new):
    """``darl.train.<old>`` (before Stage II training was the package ``darl.train.stage2``)
    re-exports ``darl.train.stage2.<new>``: the same objects, not copies."""
    import importlib

    was = importlib.import_module(f"darl.train.{old}")
    now = importlib.import_module(f"darl.train.stage2.{new}")
    public = {k for k in vars(now) if not k.startswith("_")}
    assert public <= set(vars(was))
    assert all(getattr(was, k) is getattr(now, k) for k in public)


# --------------------------------------------------------------------------------------
# no import cycle among the modules of darl.reproduce


def _module_exists(name: str) -> bool:
    rel = Path(*name.split("."))
    return (SRC.parent / rel).with_suffix(".py").is_file() or (SRC.parent / rel).is_dir()


def _module_edges(path: Path, module: str) -> set[str]:
    """Every ``darl`` module ``module`` imports (function-level imports included), with
    ``from darl.pkg import mod`` resolved to ``darl.pkg.mod`` when that is a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "darl"}
        elif isinstance(node, ast.ImportFrom):
            name = _from_name(node, package)
            if name.split(".")[0] != "darl":
                continue
            for alias in node.names:
                sub = f"{name}.{alias.name}"
                found.add(sub if _module_exists(sub) else name)
    return found - {module}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (node -> nodes it imports) as a path, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m) :] + [m]
            if m not in state and (c := visit(m)) is not None:
                return c
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)) is not None:
            return c
    return None


def _package_graph(package: str) -> dict[str, set[str]]:
    """The import graph among the modules of ``package`` (``darl.reproduce``)."""
    files = sorted((SRC.parent / Path(*package.split("."))).glob("*.py"))
    graph = {}
    for path in files:
        module = _module_name(path)
        graph[module] = {m for m in _module_edges(path, module) if m.startswith(package + ".")}
    return graph


def test_reproduce_modules_import_no_cycle():
    """``runner`` dispatches to ``onejob``, ``batch`` and ``ray_executor``; they share
    ``jobdirs`` and ``jobs`` and import no module back."""
    graph = _package_graph("darl.reproduce")
    assert {"darl.reproduce.runner", "darl.reproduce.batch"} <= set(graph)
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
    for executor in ("batch", "ray_executor", "onejob", "jobdirs"):
        assert "darl.reproduce.runner" not in graph[f"darl.reproduce.{executor}"], executor


def test_the_cycle_check_finds_a_function_level_import_cycle(tmp_path):
    """The checker itself: ``from darl.reproduce import runner`` inside a function counts."""
    path = tmp_path / "probe.py"
    path.write_text("def f():\n    from darl.reproduce import runner\n")
    assert _module_edges(path, "darl.reproduce.probe") == {"darl.reproduce.runner"}
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycle(graph) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "d": {"a", "b"}}) is None
