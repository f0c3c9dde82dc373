"""The checked-in type stubs (python/boxwood/_core.pyi, nanobind stubgen output) name exactly what the
module has, and every public name of the package is documented."""
from __future__ import annotations

import ast
import inspect
from pathlib import Path

import boxwood
from boxwood import _core

STUB = Path(boxwood.__file__).with_name("_core.pyi")
REGENERATE = "python -m nanobind.stubgen -m boxwood._core --exclude-values -o python/boxwood/_core.pyi"


def _public(names):
    return {n for n in names if not n.startswith("_") or n in ("__init__", "__len__")}


def test_stub_names_match_the_module():
    tree = ast.parse(STUB.read_text())
    top, members = set(), {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            top.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            top.add(node.target.id)
        if isinstance(node, ast.ClassDef):
            members[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
    module = {n for n in _public(dir(_core)) if not inspect.ismodule(getattr(_core, n))}
    assert top == module, f"stale stubs: regenerate with `{REGENERATE}`"
    for cls, names in members.items():
        have = {n for n in _public(vars(getattr(_core, cls)))}
        assert names == have, f"{cls}: stale stubs: regenerate with `{REGENERATE}`"


def test_every_public_name_is_documented_and_the_package_is_typed():
    assert Path(boxwood.__file__).with_name("py.typed").exists()
    for name in boxwood.__all__:
        obj = getattr(boxwood, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), name
        if inspect.isclass(obj):
            for member, value in vars(obj).items():
                if not member.startswith("_") and (inspect.isfunction(value) or isinstance(value, (property, classmethod))):
                    assert inspect.getdoc(getattr(obj, member)), f"{name}.{member}"
