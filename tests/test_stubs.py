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
    constants = {n.target.id for n in _stub_tree().body if isinstance(n, ast.AnnAssign)}
    stubbed = set(classes) | constants | {n.name for n in _stub_tree().body if isinstance(n, ast.FunctionDef)}
    assert constants <= exported, constants - exported
    assert exported - {"core"} <= stubbed | {"FloatArray", "ArrayLike"}, exported - stubbed
    for name, node in classes.items():
        cls = getattr(core, name)
        members = {f.name for f in node.body if isinstance(f, ast.FunctionDef)}
        for member in members:
            assert hasattr(cls, member), f"{name}.{member}"
        if not issubclass(cls, BaseException):
            public = {m for m in vars(cls) if not m.startswith("_")}
            assert public <= members, f"{name}: unstubbed {public - members}"


def test_every_exposed_function_documents_its_arguments_returns_and_errors():
    functions = (
        "fit_weak_perspective",
        "fit_full_perspective",
        "fit_weak_perspective_batch",
        "fit_full_perspective_batch",
        "rotation_error_deg",
        "project_to_so3",
        "check_intrinsics",
    )
    for name in functions:
        doc = getattr(core, name).__doc__ or ""
        assert "Args:" in doc and "Returns:" in doc and "Raises:" in doc, name
    for name in ("ShapeModel", "ShapeModel.from_instances"):
        obj = core.ShapeModel if name == "ShapeModel" else core.ShapeModel.from_instances
        assert "Args:" in (obj.__doc__ or "") and "Raises:" in (obj.__doc__ or ""), name


def test_import_semkp_rs_does_not_load_the_image_stack():
    """A fit-only user does not pay for ONNX Runtime and OpenCV: they load on first use."""
    import subprocess
    import sys

    code = (
        "import sys, semkp_rs as sk; assert sk.fit_weak_perspective and sk.FitOptions(); "
        "print(','.join(m for m in ('onnxruntime', 'cv2', 'torch') if m in sys.modules)); "
        "sk.PoseEstimator; print('onnxruntime' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[:2] == ["", "True"]
