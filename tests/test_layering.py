"""The import rules of the house (issue #10), read from the code with ``ast`` (imports inside
functions included, so a cycle hidden in a function body is seen too):

- nothing in ``catavs/`` (the library, its stages, the loop, the runtime) imports the services or
  the CLI: layers go library -> stages -> loop -> services -> CLI, never back;
- ``catavs/image/`` (measuring images) imports nothing of ``catavs.pipeline`` (the stages built on it);
- no import cycle among the modules of ``catavs/``, ``services/``, ``cli/``, ``schemas/`` at module
  level (imports inside functions are the way to defer a cost, never to hide a cycle: the
  rules above cover them).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: package folder -> its import name (pyproject's package-dir: services/, cli/, schemas/ install inside catavs)
PACKAGES = {"catavs": "catavs", "services": "catavs.services", "cli": "catavs.cli", "schemas": "catavs.schemas"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    parts = [PACKAGES[rel.parts[0]], *rel.parts[1:]]
    parts[-1] = parts[-1].removesuffix(".py")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for folder in PACKAGES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, *, top_level_only: bool = False) -> set[str]:
    """The catavs modules ``module`` imports (``from X import name`` counts X.name when that is a
    module); with ``top_level_only``, only the imports run when the module is imported (not those
    inside functions, nor under ``if TYPE_CHECKING``)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_package = path.name == "__init__.py"
    nodes = []
    if top_level_only:
        stack = list(tree.body)
        while stack:
            node = stack.pop()
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                stack.extend(node.orelse)
                continue
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                nodes.append(node)
            stack.extend(ast.iter_child_nodes(node))
    else:
        nodes = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
            continue
        target = _resolve(module, is_package, node)
        found.add(target)
        found.update(f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES)
    return {m for m in found if m == "catavs" or m.startswith("catavs.")}


def _under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _library_modules() -> list[str]:
    return [m for m in MODULES if not any(_under(m, p) for p in ("catavs.services", "catavs.cli", "catavs.schemas"))]


def violations(importers: list[str], forbidden: tuple[str, ...]) -> list[str]:
    return sorted(f"{m} imports {t}" for m in importers for t in imports_of(m)
                  if any(_under(t, f) for f in forbidden))


def test_the_rules_see_imports_inside_functions_and_relative_ones():
    # the parser itself: the known facts of this tree, so a rule that reads nothing cannot pass
    assert "catavs.runtime.service" in imports_of("catavs.services.common") | imports_of("catavs.services.camera")
    assert "catavs.recording.core" in imports_of("catavs.recording.typed")  # ``from .core import ...``
    lazy = imports_of("catavs.cli.sim") - imports_of("catavs.cli.sim", top_level_only=True)
    assert "catavs.recording.runs" in lazy  # imported inside a command function


def test_the_library_imports_neither_the_services_nor_the_cli():
    assert violations(_library_modules(), ("catavs.services", "catavs.cli")) == []


def test_the_services_do_not_import_the_cli():
    services = [m for m in MODULES if _under(m, "catavs.services")]
    assert violations(services, ("catavs.cli",)) == []


def test_the_schemas_import_only_schemas_and_the_error_tree():
    schemas = [m for m in MODULES if _under(m, "catavs.schemas")]
    bad = [v for v in violations(schemas, ("catavs",))
           if not any(v.endswith(f" imports {ok}") for ok in ("catavs", "catavs.errors", "catavs.geometry"))
           and " imports catavs.schemas" not in v]
    assert bad == []


def test_image_measurement_imports_nothing_of_the_pipeline():
    image = [m for m in MODULES if _under(m, "catavs.image")]
    assert violations(image, ("catavs.pipeline", "catavs.runner")) == []


def test_the_stages_import_no_registry_no_service_and_no_cli():
    stages = [m for m in MODULES if _under(m, "catavs.pipeline")]
    assert violations(stages, ("catavs.runner", "catavs.services", "catavs.cli")) == []


SWITCH = re.compile(r"isinstance\([^)]*(ArmScenario|PioneerScenario)|\"arm\" if .* else \"pioneer\"")


def test_the_robot_switch_is_written_once():
    """No ``isinstance(..., ArmScenario / PioneerScenario)`` or ``"arm" if ... else "pioneer"``
    outside the registry (catavs/runner/robots.py), in the library, the services and the CLI."""
    assert SWITCH.search('robot = "arm" if isinstance(sc, ArmScenario) else "pioneer"')  # the rule can fail
    bad = [f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
           for path in MODULES.values() if path != ROOT / "catavs" / "runner" / "robots.py"
           for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if SWITCH.search(line)]
    assert bad == []


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), or a module importing itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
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


def _package_edges(module: str, target: str) -> set[str]:
    """Importing ``a.b.c`` runs ``a/__init__`` and ``a.b/__init__`` first: edges to those too."""
    parts = target.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts) + 1)} & set(MODULES) - {module}


def module_graph() -> dict[str, set[str]]:
    graph = {}
    for m in MODULES:
        edges = set()
        for t in imports_of(m, top_level_only=True):
            edges |= {p for p in _package_edges(m, t) if not _under(m, p)}  # a package's own __init__ runs first
        graph[m] = edges
    return graph


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_at_module_level():
    assert _cycles(module_graph()) == []


def test_every_import_in_the_tree_resolves_those_inside_functions_too():
    """A lazy import of a moved or deleted module fails only when its function runs (a refactor's
    trap): every ``from catavs... import name`` anywhere in the tree must resolve now."""
    import importlib

    bad = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _resolve(module, path.name == "__init__.py", node)
            if not _under(target, "catavs"):
                continue
            try:
                mod = importlib.import_module(target)
            except ImportError as exc:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {target} ({exc})")
                continue
            for alias in node.names:
                if alias.name != "*" and not hasattr(mod, alias.name):
                    try:
                        importlib.import_module(f"{target}.{alias.name}")
                    except ImportError:
                        bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {target}.{alias.name} is missing")
    assert bad == []


# --- the robot switch, read from the syntax tree ---------------------------------------------------

#: The one place that decides by the robot's kind (the registry) and the tables that name the kinds:
#: the scenario schema (its ``kind`` tags) and the topic table (the key spaces ``catavs/<robot>``).
SWITCH_HOME = {"catavs/runner/robots.py", "catavs/scenario.py", "catavs/recording/topics.py"}
#: Tools that take one robot only: a precondition with its own error, not a branch (file: the line).
ONE_ROBOT_TOOLS = {"catavs/bench/loop.py": 'if robot_of(sc) != "arm":',  # the arm's tracker path, its lines
                   "catavs/study.py": 'if robot_of(scenario) != "arm":'}  # the convergence study of the arm
ROBOT_NAMES = {"arm", "pioneer"}
PER_ROBOT_TYPES = {"ArmScenario", "PioneerScenario", "ArmPlant", "PioneerPlant", "ArmRunResult", "PioneerRunResult",
                   "ArmCommandMessage", "PioneerCommandMessage", "ArmStateMessage", "PioneerStateMessage"}


def _names_in(node: ast.AST) -> set[str]:
    return {n.id if isinstance(n, ast.Name) else n.attr for n in ast.walk(node)
            if isinstance(n, (ast.Name, ast.Attribute))}


def _robot_name(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value in ROBOT_NAMES


def robot_switches(source: str) -> list[tuple[int, str]]:
    """Where ``source`` decides by the robot's kind: a comparison with a robot's name (``== "arm"``,
    ``!= "pioneer"``, ``in ("arm", "pioneer")``), a hand-written table of robot names (a dict keyed
    by them, a tuple or set of them), an ``isinstance`` test against a per-robot type."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            listed = [e for s in sides if isinstance(s, (ast.Tuple, ast.List, ast.Set)) for e in s.elts]
            if any(_robot_name(s) for s in sides + listed):
                out.append((node.lineno, "compares with a robot's name"))
        elif isinstance(node, ast.Dict) and sum(_robot_name(k) for k in node.keys if k is not None) >= 2:
            out.append((node.lineno, "a table keyed by robot names"))
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)) and sum(_robot_name(e) for e in node.elts) >= 2:
            out.append((node.lineno, "a hand-written list of robot names"))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id in ("isinstance", "issubclass") and len(node.args) == 2
              and _names_in(node.args[1]) & PER_ROBOT_TYPES):
            out.append((node.lineno, "an isinstance test of a per-robot type"))
    return sorted(set(out))


def test_the_switch_finder_finds_every_form_of_the_switch():
    forms = ['if robot == "arm":\n    pass', 'x = 6 if self.robot != "pioneer" else 2',
             'ok = kind in ("arm", "pioneer")', 'f = {"arm": a, "pioneer": p}[k]',
             'for r in ("arm", "pioneer"):\n    pass',
             'if isinstance(sc, ArmScenario):\n    pass', 'arm = isinstance(sc, (schemas.PioneerScenario, X))']
    for form in forms:
        assert robot_switches(form), form
    assert robot_switches('topic = depth_topic("pioneer")\nrobot = robot_for(sc).name\nok = kind in ROBOTS') == []


def test_the_robot_switch_appears_once():
    """Only the registry decides by the robot's kind (its entry names everything that differs);
    the scenario schema and the topic table name the kinds; every other module of the library,
    the services and the CLI asks the entry (:func:`catavs.runner.robots.robot_for`)."""
    bad = []
    for path in MODULES.values():
        rel = str(path.relative_to(ROOT))
        if rel in SWITCH_HOME:
            continue
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        for lineno, what in robot_switches(text):
            if ONE_ROBOT_TOOLS.get(rel) == lines[lineno - 1].strip():
                continue
            bad.append(f"{rel}:{lineno}: {what}: {lines[lineno - 1].strip()}")
    assert bad == []


def test_the_registry_the_topic_table_and_the_scenario_kinds_name_the_same_robots():
    import typing

    from catavs.recording.topics import ROBOTS as KEY_SPACES
    from catavs.runner.robots import ROBOTS
    from catavs.scenario import ArmScenario, PioneerScenario

    kinds = {typing.get_args(t.model_fields["kind"].annotation)[0] for t in (ArmScenario, PioneerScenario)}
    assert tuple(ROBOTS) == KEY_SPACES
    assert set(ROBOTS) == kinds
    assert all(typing.get_args(r.scenario_type.model_fields["kind"].annotation) == (name,)
               for name, r in ROBOTS.items())
    assert all(name == robot.name for name, robot in ROBOTS.items())
