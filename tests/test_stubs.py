"""The type stubs of the Rust extension match what it exports: names, parameters, members."""

import ast
import inspect
from pathlib import Path

import semkp_rs._core as core

STUBS = Path(core.__file__).with_name("_core.pyi")


def _stub_tree():
    return ast.parse(STUBS.read_text())


def test_every_stubbed_function_has_the_module_signature():
    functions = [n for n in _stub_tree().body if isinstance(n, ast.FunctionDef)]
    assert functions
    for node in functions:
        sig = inspect.signature(getattr(core, node.name))
        positional = [n for n, p in sig.parameters.items() if p.kind != p.KEYWORD_ONLY]
        keyword_only = [n for n, p in sig.parameters.items() if p.kind == p.KEYWORD_ONLY]
        assert positional == [a.arg for a in node.args.args], node.name
        assert keyword_only == [a.arg for a in node.args.kwonlyargs], node.name


def test_every_stubbed_class_member_exists_and_nothing_public_is_unstubbed():
    classes = {n.name: n for n in _stub_tree().body if isinstance(n, ast.ClassDef)}
    exported = {n for n in dir(core) if not n.startswith("_")}
    stubbed = set(classes) | {n.name for n in _stub_tree().body if isinstance(n, ast.FunctionDef)}
    assert exported - {"core"} <= stubbed | {"FloatArray", "ArrayLike"}, exported - stubbed
    for name, node in classes.items():
        cls = getattr(core, name)
        members = {f.name for f in node.body if isinstance(f, ast.FunctionDef)}
        for member in members:
            assert hasattr(cls, member), f"{name}.{member}"
        if not issubclass(cls, BaseException):
            public = {m for m in vars(cls) if not m.startswith("_")}
            assert public <= members, f"{name}: unstubbed {public - members}"
