"""The import contract between the top-level packages (the README's map states each
folder's job; this is what keeps the jobs apart).

The layering rule, lowest first; a package may import only the layers below it:

1. ``link``: the wire. No other project package.
2. ``flight``: the STM32. ``link`` only: the firmware stand-in never sees the world.
3. ``perception``'s node side (the GAP8: ``node``, ``runtime``, ``models``,
   ``model_file``, ``model_names``, ``channel``, ``quantize``, ``weights``): ``link`` only. Its offline side (dataset, training,
   evaluation) may also draw on the scene stack (``sitl.scene`` and the plain geometry
   it rests on), never on the flying world.
4. ``sitl``: the world. ``flight``, ``link`` and ``perception``'s node side (it launches
   the node). ``sitl.scene`` rests only on ``sitl.rotation``, ``sitl.truth``,
   ``sitl.schemas``, ``sitl.foxglove`` and ``link.argtypes``.
5. ``tools`` and ``bench``: on top; nothing below imports them, except that each CLI's
   ``bench`` command imports its benchmark. ``tools``' log readers read logs and never fly.

Checked twice: statically, every ``import`` statement in the source (function-level ones
included); and dynamically, the modules an entry point really loads, in a fresh process.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("link", "flight", "perception", "sitl", "tools", "bench")
NODE_SIDE = ("perception.node", "perception.runtime", "perception.models",
             "perception.model_file", "perception.model_names", "perception.channel",
             "perception.quantize", "perception.weights")
#: What the scene stack and perception's offline side may use of sitl beyond sitl.scene.
SCENE_BASE = ("sitl.rotation", "sitl.truth", "sitl.schemas", "sitl.foxglove", "link.argtypes")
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
                    # `from sitl import schemas` imports sitl.schemas: keep the name
                    names = [f"{node.module}.{alias.name}" for alias in node.names]
                elif isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                else:
                    continue
                found.update(n for n in names if n.split(".")[0] in PACKAGES)
    return imports


IMPORTS = _project_imports()


def _allowed(module: str) -> tuple[str, ...]:
    top = module.split(".")[0]
    if top == "link":
        return ("link",)
    if top == "flight":
        return ("flight", "link")
    if _within(module, NODE_SIDE):
        return ("perception", "link")
    if top == "perception":
        return ("perception", "link", "sitl.scene", "sitl.scoring", *SCENE_BASE)
    if _within(module, ("sitl.scene",)):
        return ("sitl.scene", *SCENE_BASE)
    if top == "sitl":
        return ("sitl", "flight", "link", *NODE_SIDE, "perception")
    return PACKAGES  # tools, bench: anything below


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


def test_perception_imports_only_the_scene_stack_of_sitl():
    perception_sitl = {name for module, names in IMPORTS.items() if module.startswith("perception")
                       for name in names if name.startswith("sitl")}
    assert perception_sitl, "perception's dataset draws on sitl.scene: expected some imports"
    assert all(_within(n, ("sitl.scene", "sitl.scoring", *SCENE_BASE)) for n in perception_sitl)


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
    ("perception.node", {"sitl", "flight", "tools", "bench", "jsbsim", "cv2"}),
    ("perception.runtime", {"sitl", "flight", "tools", "bench", "jsbsim", "cv2"}),
    # the log analysis CLI: reads logs, never flies
    ("tools.flightlog_cli", {"jsbsim", "torch", "bench"}),
])
def test_entry_points_load_only_their_layers(entry, forbidden):
    assert _loaded_by(entry) & forbidden == set()


def test_log_reading_tools_never_import_the_world():
    for module, names in IMPORTS.items():
        if module.startswith("tools") and not _within(module, FLYING_TOOLS):
            flying = {n for n in names if _within(n, ("sitl.world", "sitl.campaign", "sitl.stm32",
                                                       "sitl.gap8", "perception.node"))}
            assert not flying, f"{module} imports {flying}"
