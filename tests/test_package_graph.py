"""The package graph: hazmodel is a leaf, sitl_sim never imports planner, and in planner only
the two wiring modules import sitl_sim.

Every ``.py`` file of a package is parsed and walked whole (function bodies and
``TYPE_CHECKING`` blocks included) for the modules it names:

* ``import x`` and ``from x import y`` (``x.y`` too, in case ``y`` is a submodule),
  relative imports resolved against the file's own package;
* string imports: a constant passed to ``importlib.import_module``, ``__import__``
  or ``importlib.util.find_spec`` (a relative name resolved against ``package=``);
* any string constant that is a dotted module name (``"planner"``, ``"planner.x"``),
  which catches a module name kept in a table and imported later.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_IMPORT_FUNCTIONS = {"import_module", "__import__", "find_spec"}
_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*")

# The only places in planner that may name sitl_sim: experiment/headless.py (the experiment
# runner plays the vehicles against the simulated world in-process) and service/rehearsal.py
# (starts the simulated fleet for `hazfleet rehearse`).
PLANNER_SITL_WIRING = {"planner/experiment/headless.py", "planner/service/rehearsal.py"}
# planner/cli.py is the `hazfleet` entry point: its subcommand table names "sitl_sim.cli"
# so that `hazfleet sim` is registered, loaded lazily through importlib. That is the
# command line wiring subcommands together, not the planner depending on the simulator,
# so exactly that one string (and no import statement) is allowed there.
PLANNER_CLI_ALLOWED = {("planner/cli.py", "sitl_sim.cli")}


def _resolve(name: str, level: int, package: str) -> str | None:
    """``name`` imported ``level`` dots up from ``package``; None if it leaves the tree."""
    if level == 0:
        return name
    parts = package.split(".") if package else []
    if level - 1 > len(parts):
        return None
    base = ".".join(parts[: len(parts) - (level - 1)])
    return f"{base}.{name}" if base and name else (base or name)


def _string_arg(call: ast.Call, position: int, keyword: str) -> str | None:
    if len(call.args) > position:
        node = call.args[position]
    else:
        node = next((k.value for k in call.keywords if k.arg == keyword), None)
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    return None


def named_modules(source: str, module: str, is_package: bool) -> Iterator[tuple[int, str, str]]:
    """``(line, module name, how)`` for every module ``source`` names (see the module doc)."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, "import"
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", node.level, package)
            if base is None:
                continue
            if base:
                yield node.lineno, base, "from-import"
            for alias in node.names:
                if alias.name != "*":
                    yield node.lineno, f"{base}.{alias.name}" if base else alias.name, "from-import"
        elif isinstance(node, ast.Call):
            func = node.func
            fname = func.id if isinstance(func, ast.Name) else (
                func.attr if isinstance(func, ast.Attribute) else None)
            if fname not in _IMPORT_FUNCTIONS:
                continue
            name = _string_arg(node, 0, "name")
            if name is None:
                continue
            level = len(name) - len(name.lstrip("."))
            if level:
                anchor = _string_arg(node, 1, "package")
                if anchor is None:
                    continue  # a relative name needs package=, or it fails at run time
                resolved = _resolve(name[level:], level, anchor)
                if resolved:
                    yield node.lineno, resolved, "string import"
            else:
                yield node.lineno, name, "string import"
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _MODULE_NAME.fullmatch(node.value):
                yield node.lineno, node.value, "string literal"


def _under(name: str, tops: tuple[str, ...]) -> bool:
    return any(name == top or name.startswith(top + ".") for top in tops)


def _files(package: str) -> list[Path]:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no .py files under {package}/"
    return files


def _offences(package: str, forbidden: tuple[str, ...]) -> Iterator[tuple[str, int, str, str]]:
    for path in _files(package):
        rel = path.relative_to(ROOT)
        parts = rel.with_suffix("").parts
        is_package = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_package else parts)
        seen = set()  # one report per line and kind (not also `x.y` for `from x import y`)
        for line, name, how in named_modules(path.read_text(encoding="utf-8"), module, is_package):
            if _under(name, forbidden) and (line, how) not in seen:
                seen.add((line, how))
                yield rel.as_posix(), line, name, how


def _report(offences) -> list[str]:
    return [f"{path}:{line}: {name} ({how})" for path, line, name, how in offences]


def test_sitl_sim_never_imports_planner():
    """No module of sitl_sim names planner in any way: import statements, from-imports,
    relative imports, imports in functions or TYPE_CHECKING blocks, string imports or
    module-name string constants (sitl_sim depends on hazmodel, fleet_link and itself)."""
    assert _report(_offences("sitl_sim", ("planner",))) == []


def test_only_the_wiring_modules_of_planner_import_sitl_sim():
    """In planner only experiment/headless.py and service/rehearsal.py import sitl_sim (same thoroughness,
    string imports included); planner/cli.py may name exactly "sitl_sim.cli" as a string,
    in its subcommand table (the `hazfleet sim` entry point), and import nothing of it."""
    offences = [
        o for o in _offences("planner", ("sitl_sim",))
        if o[0] not in PLANNER_SITL_WIRING
        and not ((o[0], o[2]) in PLANNER_CLI_ALLOWED and o[3] in ("string literal", "string import"))
    ]
    assert _report(offences) == []


#: the planner service at run time: the shell and its parts (the wiring that opens links,
#: planner/service/wiring.py, is not among them)
SERVICE_SHELL = ("planner/service/shell.py", "planner/service/actions.py",
                 "planner/service/discovery.py")
#: the one part of fleet_link the shell may name: the fleet facade (package and modules)
FLEET_FACADE = "fleet_link.fleet"


def _module_of(rel: str) -> tuple[str, bool]:
    parts = Path(rel).with_suffix("").parts
    is_package = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_package else parts), is_package


def test_the_service_shell_speaks_to_the_fleet_only_through_the_facade():
    """The service shell (same thoroughness: function bodies, string imports, module-name
    strings) names no pymavlink and no fleet_link module but the fleet facade
    (fleet_link/fleet/); and the facade is what it does name."""
    offences, named = [], set()
    for rel in SERVICE_SHELL:
        module, is_package = _module_of(rel)
        for line, name, how in named_modules((ROOT / rel).read_text(encoding="utf-8"), module,
                                             is_package):
            if _under(name, ("fleet_link",)):
                named.add(rel)
            if _under(name, ("pymavlink",)) or (
                    _under(name, ("fleet_link",)) and not _under(name, (FLEET_FACADE,))):
                offences.append(f"{rel}:{line}: {name} ({how})")
    assert offences == []
    assert "planner/service/shell.py" in named  # the scan saw the facade's import


def _mavlink_names() -> frozenset[str]:
    from pymavlink.dialects.v20 import common as m2

    names = {cls.msgname for cls in m2.mavlink_map.values()}
    for enum, entries in m2.enums.items():
        names.add(enum)
        names.update(e.name for e in entries.values())
    return frozenset(n for n in names if "_" in n or n.isupper())


def test_the_service_shell_holds_no_mavlink_message_name_or_constant():
    """No identifier or string of the service shell is a MAVLink message name
    (STATUSTEXT, MISSION_CURRENT, DEBUG_FLOAT_ARRAY...) or a MAV_* enum or value name:
    those live behind the fleet facade."""
    known = _mavlink_names()
    assert {"STATUSTEXT", "MISSION_CURRENT", "MAV_AUTOPILOT_INVALID"} <= known
    offences = []
    for rel in SERVICE_SHELL:
        for node in ast.walk(ast.parse((ROOT / rel).read_text(encoding="utf-8"))):
            if isinstance(node, ast.Name | ast.Attribute):
                words = [node.id if isinstance(node, ast.Name) else node.attr]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                words = re.findall(r"[A-Za-z_][A-Za-z0-9_]*", node.value)
            else:
                continue
            offences += [f"{rel}:{node.lineno}: {w}" for w in words if w in known]
    assert offences == []


def test_hazmodel_is_a_leaf():
    """hazmodel (scenario model, site layout, world parameters) names none of planner,
    sitl_sim or fleet_link, in any of the ways above."""
    assert _report(_offences("hazmodel", ("planner", "sitl_sim", "fleet_link"))) == []


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


def test_importing_sitl_sim_loads_no_planner_module():
    """At run time: importing sitl_sim's world, truth, fleet and cli in a fresh interpreter
    loads no planner module (catches what a static scan cannot, e.g. a dependency's import)."""
    result = _run(
        "import sitl_sim.world, sitl_sim.truth, sitl_sim.fleet, sitl_sim.cli, sys; "
        "assert not any(m == 'planner' or m.startswith('planner.') for m in sys.modules)"
    )
    assert result.returncode == 0, result.stderr


def test_importing_hazmodel_loads_no_other_project_package():
    """At run time: importing every hazmodel module in a fresh interpreter loads none of
    planner, sitl_sim or fleet_link."""
    result = _run(
        "import hazmodel.errors, hazmodel.scenario, hazmodel.layout, hazmodel.world_params, "
        "hazmodel.dynamics, sys; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('planner', 'sitl_sim', 'fleet_link')]; "
        "assert not bad, bad"
    )
    assert result.returncode == 0, result.stderr


#: modules that once re-exported names moved to hazmodel: gone, so that every name has one
#: import path
REMOVED_SHIMS = ("planner.scenario", "planner.layout")


@pytest.mark.parametrize("name", REMOVED_SHIMS)
def test_no_reexport_shims(name):
    """Each name has one import path: the former re-export modules do not import, and
    ``planner.errors`` no longer carries the scenario's error (it is
    ``hazmodel.errors.ScenarioError``, a ModelError, not a PlannerError)."""
    import hazmodel.errors
    import planner.errors

    result = _run(f"import {name}")
    assert result.returncode != 0 and "ModuleNotFoundError" in result.stderr, result.stderr
    assert not hasattr(planner.errors, "ScenarioError")
    assert issubclass(hazmodel.errors.ScenarioError, hazmodel.errors.ModelError)


def test_planner_modules_define_what_they_export():
    """No module of planner lists in ``__all__`` a name it only imports (a re-export): the
    name's one home is the module that defines it."""
    offences = []
    for path in _files("planner"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        defined, imported, exported = set(), set(), []
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                defined.add(node.name)
            elif isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for target in targets:
                    for leaf in ast.walk(target):
                        if isinstance(leaf, ast.Name):
                            defined.add(leaf.id)
                if (isinstance(node, ast.Assign) and any(
                        isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)
                        and isinstance(node.value, ast.List | ast.Tuple)):
                    exported = [e.value for e in node.value.elts if isinstance(e, ast.Constant)]
            elif isinstance(node, ast.ImportFrom):
                imported.update(a.asname or a.name for a in node.names)
        offences += [f"{path.relative_to(ROOT)}: {name}" for name in exported
                     if name in imported and name not in defined]
    assert offences == []


@pytest.mark.parametrize(("source", "module", "expected"), [
    ("import planner.core", "sitl_sim.x", "planner.core"),
    ("from planner import core", "sitl_sim.x", "planner.core"),
    ("def f():\n    from planner.headless import world_params", "sitl_sim.x", "planner.headless"),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from planner.scenario import S",
     "sitl_sim.x", "planner.scenario"),
    ("from .. import planner", "sitl_sim.x", "planner"),
    ("from ..planner import core", "sitl_sim.x", "planner.core"),
    ("import importlib\nimportlib.import_module('planner.headless')", "sitl_sim.x",
     "planner.headless"),
    ("import importlib\nimportlib.import_module('.headless', package='planner')", "sitl_sim.x",
     "planner.headless"),
    ("__import__('planner')", "sitl_sim.x", "planner"),
    ("import importlib.util\nimportlib.util.find_spec(name='planner.cli')", "sitl_sim.x",
     "planner.cli"),
    ("MODULES = ('fleet_link.cli', 'planner.service_cli')", "sitl_sim.x", "planner.service_cli"),
])
def test_the_scan_sees_every_kind_of_import(source, module, expected):
    """The scanner itself: each way of naming a module is reported, so an empty report
    above means no import, not a blind spot."""
    names = {name for _, name, _ in named_modules(textwrap.dedent(source), module, False)}
    assert expected in names


def test_the_scan_ignores_prose_and_own_relative_imports():
    """Docstrings and messages that mention a package in a sentence are not module names,
    and a relative import inside sitl_sim stays inside sitl_sim."""
    source = '"""Built like planner.headless does."""\nfrom .world import HazardWorld\nx = "the planner"\n'
    names = {name for _, name, _ in named_modules(source, "sitl_sim.truth", False)}
    assert not any(_under(n, ("planner",)) for n in names)
    assert "sitl_sim.world" in names
