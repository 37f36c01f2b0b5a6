"""The import contract between the top-level packages: the rule that docs/design.md and
the README's map state, checked exactly, package by package.

The layering, lowest first; each package may import only what its row names (and
itself):

==================  ================================================================
package             may import
==================  ================================================================
``link``            nothing of the project (the wire, the camera geometry, CLI checks)
``log``             nothing of the project (the log's schema, writer and reader)
``flight``          ``link`` (the STM32 never sees the world)
``scene``           ``link`` (what the camera sees, shared by the world and the dataset)
``perception.node`` ``link`` (what the GAP8 runs)
``perception``      ``link``, ``scene``, ``perception.node`` (the offline tools)
``sitl``            ``link``, ``log``, ``flight``, ``scene``, ``perception.node``
``tools``           everything below (``tools``' log readers never fly)
``bench``           everything below
==================  ================================================================

Nothing below ``tools`` and ``bench`` imports them, except that each CLI's ``bench``
command imports its benchmark. Checked twice: statically, every ``import`` statement in
the source (function-level ones included); and dynamically, the modules an entry point
really loads, in a fresh process.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("link", "log", "flight", "scene", "perception", "sitl", "tools", "bench")
#: Each package (most specific prefix first wins) and what it may import besides itself.
RULE = {
    "link": (),
    "log": (),
    "flight": ("link",),
    "scene": ("link",),
    "perception.node": ("link",),
    "perception": ("link", "scene", "perception.node"),
    "sitl": ("link", "log", "flight", "scene", "perception.node"),
    "tools": ("link", "log", "flight", "scene", "perception", "sitl"),
    "bench": ("link", "log", "flight", "scene", "perception", "sitl"),
}
#: The CLI modules whose `bench` command imports a benchmark.
CLI_BENCH = {"link.cli": ("bench.link",), "sitl.cli": ("bench.world", "bench.closed_loop"),
             "perception.cli": ("bench.perception",)}
#: tools modules that fly or linearise the airframe on purpose (the rest only read logs).
FLYING_TOOLS = ("tools.estimator_accuracy", "tools.loops", "tools.loops_cli")


def _within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _project_imports() -> dict[str, set[str]]:
    """Module → the project names its source imports (``pkg.module`` or
    ``pkg.module.attribute``; absolute imports only: the project uses no relative ones,
    which this also checks)."""
    imports: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            found = imports.setdefault(module, set())
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom):
                    assert node.level == 0, f"{module}: relative import"
                    # `from sitl import scoring` imports sitl.scoring: keep the name
                    names = [f"{node.module}.{alias.name}" for alias in node.names]
                elif isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                else:
                    continue
                found.update(n for n in names if n.split(".")[0] in PACKAGES)
    return imports


IMPORTS = _project_imports()


def package_of(module: str) -> str:
    """The row of :data:`RULE` that governs ``module``: its longest matching prefix."""
    return max((p for p in RULE if _within(module, (p,))), key=len)


def _allowed(module: str) -> tuple[str, ...]:
    package = package_of(module)
    return (package, *RULE[package])


def _violations() -> list[str]:
    found = []
    for module, names in sorted(IMPORTS.items()):
        allowed = _allowed(module)
        bench = CLI_BENCH.get(module)
        for name in sorted(names):
            if bench is not None and _within(name, bench):
                continue
            if not _within(name, allowed):
                found.append(f"{module} imports {name}")
    return found


def test_every_import_obeys_the_layering_rule():
    assert _violations() == []


def test_the_checker_catches_a_violation():
    """The static check is not vacuous: an import it must refuse, added by hand."""
    IMPORTS.setdefault("flight.commander", set()).add("sitl.world")
    try:
        assert "flight.commander imports sitl.world" in _violations()
    finally:
        IMPORTS["flight.commander"].discard("sitl.world")


def test_the_rule_is_the_one_the_issue_states():
    """The three boundaries the architecture issue names, checked on their own."""
    for module, names in IMPORTS.items():
        if module.startswith("perception"):
            assert not {n for n in names if _within(n, ("sitl",))}, module
        if module.startswith("scene"):
            assert not {n for n in names if _within(n, ("sitl", "flight", "perception", "tools",
                                                        "bench", "log"))}, module
        if module.startswith("perception.node"):
            assert all(_within(n, ("link", "perception.node")) for n in names), module


def test_the_checker_refuses_each_boundary_crossing():
    """Each row is enforced: one forbidden import per boundary, added by hand."""
    crossings = {"perception.dataset": "sitl.world", "perception.node.process": "perception.data",
                 "scene.camera": "log.schemas", "sitl.world": "perception.dataset",
                 "log.writer": "sitl.world", "link.wire": "flight.app"}
    for module, name in crossings.items():
        IMPORTS.setdefault(module, set()).add(name)
    try:
        found = set(_violations())
        for module, name in crossings.items():
            assert f"{module} imports {name}" in found
    finally:
        for module, name in crossings.items():
            IMPORTS[module].discard(name)


def test_nothing_below_imports_tools_or_bench():
    for module, names in IMPORTS.items():
        if module.split(".")[0] in ("tools", "bench"):
            continue
        for name in names:
            if _within(name, ("tools",)) or (_within(name, ("bench",)) and module not in CLI_BENCH):
                pytest.fail(f"{module} imports {name}")


def _loaded_by(module: str) -> set[str]:
    """Top-level names of every module that importing ``module`` loads, in a fresh process."""
    code = (f"import sys, json, {module}; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    return set(json.loads(out.stdout))


@pytest.mark.process
@pytest.mark.parametrize("entry, forbidden", [
    # the firmware: no world, no CNN, no simulator libraries
    ("flight.app", {"sitl", "perception", "tools", "bench", "jsbsim", "cv2", "torch"}),
    # the GAP8 node and the runtime it serves models with: no world, no firmware
    ("perception.node.process", {"sitl", "flight", "scene", "log", "tools", "bench", "jsbsim",
                                 "cv2", "numba"}),
    ("perception.node.runtime", {"sitl", "flight", "scene", "log", "tools", "bench", "jsbsim",
                                 "cv2", "numba"}),
    # the scene stack: no world, no firmware, no CNN, no log
    ("scene.render", {"sitl", "flight", "perception", "log", "tools", "bench", "jsbsim",
                      "torch"}),
    # the log analysis CLI: reads logs, never flies
    ("tools.flightlog_cli", {"jsbsim", "torch", "bench"}),
])
def test_entry_points_load_only_their_layers(entry, forbidden):
    assert _loaded_by(entry) & forbidden == set()


def test_log_reading_tools_never_import_the_world():
    for module, names in IMPORTS.items():
        if module.startswith("tools") and not _within(module, FLYING_TOOLS):
            flying = {n for n in names if _within(n, ("sitl.world", "sitl.campaign", "sitl.stm32",
                                                       "sitl.gap8", "perception.node.process"))}
            assert not flying, f"{module} imports {flying}"
