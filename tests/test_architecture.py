"""The import contract of docs/architecture.md, checked on the real tree.

import-linter checks the layer and forbidden contracts configured in pyproject.toml; a strongly connected
component search over the same import graph (grimp's, which counts imports inside functions) checks that no
module cycle exists. Both checks are also run on a copy of the tree with one back-edge or one cycle added, so a
contract that could not fail would fail here.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("server", "tools", "planners", "control", "drone_link", "sim", "world", "training", "prompts", "sensors")


def module_cycles(root: Path) -> list[list[str]]:
    """Every import cycle between modules of the project's packages under ``root``. Run in a fresh interpreter,
    because grimp finds packages through the import system and this process has already imported ``ROOT``'s
    (``-P``: the script's own folder, tests/, mirrors the package names and must not shadow them)."""
    out = subprocess.run([sys.executable, "-P", __file__, str(root)], cwd=root, capture_output=True, text=True,
                         timeout=240, env={"PYTHONPATH": str(root), "PATH": ""})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _cycles_of_importable_packages() -> list[list[str]]:
    """Tarjan's strongly connected components over grimp's module graph; components of one module are not
    cycles."""
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    edges = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # recursion depth is bounded by the module count (a few hundred)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for m in sorted(edges):
        if m not in index:
            visit(m)
    return cycles


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(exe), "--no-cache", "--config", str(root / "pyproject.toml")], cwd=root,
                          capture_output=True, text=True, timeout=240, env={"PYTHONPATH": str(root), "PATH": ""})


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory) -> Path:
    """The project's packages and pyproject.toml, copied so a test can add a bad import to them."""
    dst = tmp_path_factory.mktemp("tree")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pt", "*.npz"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_the_import_contracts_hold():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


def test_no_module_imports_another_that_imports_it_back():
    assert module_cycles(ROOT) == []


@contextmanager
def function_import_added(module: Path, statement: str):
    """``module`` with one function holding ``statement`` appended, for the duration of the block."""
    original = module.read_text()
    module.write_text(original + f"\n\ndef _added():\n    {statement}  # noqa: F401\n")
    try:
        yield
    finally:
        module.write_text(original)


def test_a_back_edge_breaks_the_contract(tree_copy):
    with function_import_added(tree_copy / "world" / "scene.py", "from server import settings"):
        result = lint_imports(tree_copy)
    assert result.returncode != 0
    assert "world.scene -> server.settings" in result.stdout


def test_a_cycle_is_found(tree_copy):
    with function_import_added(tree_copy / "world" / "scene.py", "from world import camera"):
        cycles = module_cycles(tree_copy)
    assert ["world.camera", "world.scene"] in cycles  # world.camera already imports world.scene



def test_a_real_vehicle_module_reaching_the_simulator_breaks_the_contract(tree_copy):
    rc = tree_copy / "drone_link" / "vehicles" / "betaflight" / "rc.py"
    with function_import_added(rc, "from sim import motor"):
        result = lint_imports(tree_copy)
    assert result.returncode != 0
    assert "drone_link.vehicles.betaflight.rc -> sim.motor" in result.stdout


def test_the_real_vehicle_path_runs_with_the_simulator_unimportable(tmp_path):
    """``onboard --vehicle betaflight-serial`` on a port that does not exist, in an interpreter where ``import sim``
    fails: the node gets as far as opening the port and says what is wrong (exit 2), never an ImportError."""
    code = (
        "import sys; sys.modules['sim'] = None\n"  # a None entry makes every `import sim...` raise ImportError
        "from server.cli import main\n"
        "rc = main(['onboard', '--vehicle', 'betaflight-serial', '--port', sys.argv[1]])\n"
        "assert not any(m == 'sim' or m.startswith('sim.') for m in sys.modules if sys.modules[m] is not None)\n"
        "sys.exit(rc)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "no-such-board")], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert out.returncode == 2, out.stdout + out.stderr
    assert "no-such-board" in out.stderr and "ImportError" not in out.stderr


if __name__ == "__main__":
    print(json.dumps(_cycles_of_importable_packages()))
