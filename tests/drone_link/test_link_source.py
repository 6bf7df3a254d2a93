"""The drone link's source, read as a newcomer would: small classes, short functions, declared capabilities.

Checked on the real tree with ``ast``: no class in ``drone_link/`` keeps more than ``MAX_ATTRIBUTES`` instance
attributes, no function is longer than ``MAX_FUNCTION_LINES``, nothing is probed with ``getattr``/``hasattr``
(a vehicle says what it can do through the capability protocols of ``drone_link.vehicles.base``), and no module
reaches into another one's private attributes. Each check also runs on a snippet that breaks it, so none of them
can pass by finding nothing.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / "drone_link"
MAX_ATTRIBUTES = 20
MAX_FUNCTION_LINES = 60
# a log level by name is the one getattr the link has: it reads the logging module, not an object of ours
ALLOWED_GETATTR_TARGETS = {"logging"}


def sources() -> dict[str, ast.Module]:
    return {str(p.relative_to(ROOT.parent)): ast.parse(p.read_text()) for p in sorted(ROOT.rglob("*.py"))}


def _is_dataclass(node: ast.ClassDef) -> bool:
    return any((isinstance(d, ast.Name) and d.id == "dataclass") or (isinstance(d, ast.Call) and isinstance(
        d.func, ast.Name) and d.func.id == "dataclass") for d in node.decorator_list)


def instance_attributes(node: ast.ClassDef) -> set[str]:
    """``self.<name> = ...`` anywhere in the class's methods, plus a dataclass's fields."""
    names = set()
    if _is_dataclass(node):
        names |= {s.target.id for s in node.body if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name)}
    for fn in (n for n in node.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
        for n in ast.walk(fn):
            targets = n.targets if isinstance(n, ast.Assign) else [n.target] if isinstance(
                n, (ast.AnnAssign, ast.AugAssign)) else []
            for t in targets:
                for e in ast.walk(t):
                    if isinstance(e, ast.Attribute) and isinstance(e.value, ast.Name) and e.value.id == "self":
                        names.add(e.attr)
    return names


def big_classes(trees: dict[str, ast.Module]) -> list[str]:
    out = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                n = len(instance_attributes(node))
                if n > MAX_ATTRIBUTES:
                    out.append(f"{path}: {node.name} has {n} instance attributes")
    return out


def long_functions(trees: dict[str, ast.Module]) -> list[str]:
    out = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    out.append(f"{path}:{node.lineno} {node.name} is {n} lines")
    return out


def probes(trees: dict[str, ast.Module]) -> list[str]:
    out = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr",
                                                                                                    "hasattr"):
                target = node.args[0] if node.args else None
                if not (isinstance(target, ast.Name) and target.id in ALLOWED_GETATTR_TARGETS):
                    out.append(f"{path}:{node.lineno} {node.func.id}({ast.unparse(target) if target else ''}, ...)")
    return out


def private_reaches(trees: dict[str, ast.Module]) -> list[str]:
    """``obj._name`` where ``obj`` is not ``self``/``cls`` and the module defines no ``_name`` of its own (its own
    classes may share their insides; another module's are off limits)."""
    out = []
    for path, tree in trees.items():
        own = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self":
                own.add(node.attr)
            elif isinstance(node, ast.Name):
                own.add(node.id)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                    and node.attr not in own):
                out.append(f"{path}:{node.lineno} {ast.unparse(node)}")
    return out


CHECKS = {"big_classes": big_classes, "long_functions": long_functions, "probes": probes,
          "private_reaches": private_reaches}
BREAKERS = {
    "big_classes": "class Hoard:\n    def __init__(self):\n" + "".join(f"        self.a{i} = {i}\n" for i in range(21)),
    "long_functions": "def sprawl():\n" + "    x = 1\n" * 61,
    "probes": "def arm(vehicle):\n    if getattr(vehicle, 'arm', None):\n        vehicle.arm()\n",
    "private_reaches": "def peek(client):\n    return client._latest\n",
}


@pytest.mark.parametrize("check", sorted(CHECKS))
def test_the_link_passes(check):
    assert CHECKS[check](sources()) == []


@pytest.mark.parametrize("check", sorted(CHECKS))
def test_each_check_catches_what_it_forbids(check):
    assert CHECKS[check]({"drone_link/breaker.py": ast.parse(BREAKERS[check])}) != []
