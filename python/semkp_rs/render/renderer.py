"""Headless OpenGL rendering of posed meshes: RGB, depth and a per-instance mask in one pass.

moderngl on an EGL context (Mesa's llvmpipe on a CPU-only machine). The camera is the project's
one pinhole convention (:func:`semkp_rs.camera.project`): ``X_cam = R X + t``, x right, y down,
z forward, and pixel ``i`` covering ``[i, i+1)``. The vertex shader maps ``K X_cam`` straight to
clip space, so OpenGL's pixel-centre sampling at ``i + 0.5`` matches that convention with no
shift, and image row 0 is the top row. Faces are drawn from both sides (no culling).

Depth is the camera z of the nearest surface, written as float32 (exact, not the depth buffer's
non-linear value); 0 where no object is. The mask holds the index of the visible instance + 1.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from semkp_rs import limits
from semkp_rs.errors import RenderError
from semkp_rs.mesh import Mesh

_VERTEX_SHADER = """
#version 330
uniform mat3 R;
uniform mat3 N;         // the normals' map: R's inverse transpose (R itself for a rotation)
uniform vec3 t;
uniform vec4 intr;      // fx, fy, cx, cy
uniform float skew;
uniform vec2 size;      // width, height
uniform vec2 near_far;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
void main() {
    vec3 p = R * in_pos + t;
    v_pos = p;
    v_normal = N * in_normal;
    v_color = in_color;
    v_uv = in_uv;
    float u = intr.x * p.x + skew * p.y + intr.z * p.z;   // pixel u times z
    float v = intr.y * p.y + intr.w * p.z;                // pixel v times z
    float n = near_far.x, f = near_far.y;
    float zc = (f + n) / (f - n) * p.z - 2.0 * f * n / (f - n);
    gl_Position = vec4(2.0 * u / size.x - p.z, 2.0 * v / size.y - p.z, zc, p.z);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 light_dir;     // towards the light, camera frame
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
uniform vec3 tint;          // multiplies the albedo
uniform int use_texture;
uniform sampler2D tex;
uniform int instance;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out int out_id;
void main() {
    vec3 albedo = (use_texture == 1 ? texture(tex, v_uv).rgb : v_color) * tint;
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_pos);
    if (dot(n, view) < 0.0) n = -n;             // two-sided lighting for open meshes
    vec3 l = normalize(light_dir);
    float nl = max(dot(n, l), 0.0);
    vec3 h = normalize(l + view);
    float spec = nl > 0.0 ? pow(max(dot(n, h), 0.0), shininess) : 0.0;
    vec3 c = albedo * (ambient + diffuse * nl) * light_color + specular * spec * light_color;
    out_color = vec4(clamp(c, 0.0, 1.0), 1.0);
    out_depth = v_pos.z;
    out_id = instance;
}
"""


def _load_triton_llvm_first() -> None:
    """Load triton's native library (PyTorch's compiler backend) before Mesa's llvmpipe, if present.

    Both embed LLVM. With Mesa's copy loaded first, a later ``import torch._dynamo`` (which e.g.
    ``torch.optim.Adam`` does) segfaults the process — measured with torch 2.15 and Mesa 22.3; in
    the other order both work. Costs 0.1 s, and only where triton is installed.
    """
    import importlib.util

    try:
        if importlib.util.find_spec("triton") is not None:
            import triton._C.libtriton  # noqa: F401
    except ImportError:
        pass


def check_size(width, height) -> None:
    """Raise :class:`RenderError` unless the image size is two integers in [1, MAX_IMAGE_SIDE]."""
    for name, v in (("width", width), ("height", height)):
        limits.check_side(v, RenderError, f"image {name}", limits.MAX_IMAGE_SIDE)


def check_intrinsics(K) -> np.ndarray:
    """``K`` as a float64 3×3 array by the core's rules (``semkp_rs.check_intrinsics``), or
    :class:`RenderError` saying why not."""
    from semkp_rs._core import SemkpError
    from semkp_rs._core import check_intrinsics as core_check

    try:
        return core_check(K)
    except SemkpError as e:
        raise RenderError(f"K is not a valid intrinsics matrix: {e}") from None


@dataclass(frozen=True)
class Light:
    """Phong lighting in the camera frame; ``direction`` points from the surface towards the light."""

    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.4
    diffuse: float = 0.6
    specular: float = 0.2
    shininess: float = 20.0


@dataclass(frozen=True)
class RenderOutput:
    """``rgb`` H×W×3 uint8 (black background), ``depth`` H×W float32 camera z (0: background),
    ``mask`` H×W int32 (visible instance index + 1, 0: background)."""

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


class Renderer:
    """Renders posed meshes through a pinhole camera ``K`` into ``width × height`` images.

    Meshes are uploaded once (:meth:`add_mesh`) and drawn by key. One OpenGL context per renderer:
    make one per process.
    """

    def __init__(self, width: int, height: int, near: float = 10.0, far: float = 100000.0):
        check_size(width, height)
        if not 0 < near < far:
            raise RenderError(f"need 0 < near < far, got near={near}, far={far}")
        _load_triton_llvm_first()
        # Mesa would otherwise write its shader cache under ~/.cache; nothing outside --out is written.
        os.environ.setdefault("MESA_SHADER_CACHE_DISABLE", "true")
        try:
            import moderngl
        except ImportError:
            raise RenderError(
                "rendering needs moderngl: pip install 'semkp[render]' (and, on Debian/Ubuntu, "
                "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libgl1)"
            ) from None
        try:
            self.ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:  # moderngl raises a bare Exception when no EGL device opens
            raise RenderError(
                f"no headless OpenGL context ({e}); install EGL and Mesa: apt-get install libegl1 "
                "libegl-mesa0 libgl1-mesa-dri libgl1"
            ) from None
        self._gl = moderngl
        self.width, self.height, self.near, self.far = width, height, near, far
        self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self._color = self.ctx.renderbuffer((width, height), 4)
        self._depth_out = self.ctx.renderbuffer((width, height), 1, dtype="f4")
        self._ids = self.ctx.renderbuffer((width, height), 1, dtype="i4")
        self._zbuf = self.ctx.depth_renderbuffer((width, height))
        self.fbo = self.ctx.framebuffer([self._color, self._depth_out, self._ids], self._zbuf)
        self._meshes: dict = {}
        self._white = self.ctx.texture((1, 1), 3, bytes([255, 255, 255]))

    def add_mesh(self, key, mesh: Mesh) -> None:
        """Upload ``mesh`` under ``key`` (vertex colours, else its texture, else grey)."""
        with self.ctx:  # several renderers may share a thread: use this one's context
            self._add_mesh(key, mesh)

    def _add_mesh(self, key, mesh: Mesh) -> None:
        n = len(mesh.vertices)
        colors = mesh.colors if mesh.colors is not None else np.full((n, 3), 0.7, np.float32)
        uvs = mesh.uvs if mesh.uvs is not None else np.zeros((n, 2), np.float32)
        data = np.hstack(
            [mesh.vertices.astype(np.float32), mesh.vertex_normals().astype(np.float32), colors, uvs]
        ).astype(np.float32)
        vbo = self.ctx.buffer(data.tobytes())
        ibo = self.ctx.buffer(mesh.faces.astype(np.int32).tobytes())
        vao = self.ctx.vertex_array(
            self.program, [(vbo, "3f 3f 3f 2f", "in_pos", "in_normal", "in_color", "in_uv")], ibo
        )
        texture = None
        if mesh.texture is not None:
            tex = np.ascontiguousarray(mesh.texture[::-1])  # OpenGL's v points up
            texture = self.ctx.texture((tex.shape[1], tex.shape[0]), 3, tex.tobytes())
            texture.build_mipmaps()
        old = self._meshes.pop(key, None)
        if old is not None:
            self._release(old)
        self._meshes[key] = (vao, vbo, ibo, texture)

    def close(self) -> None:
        with self.ctx:
            for entry in self._meshes.values():
                self._release(entry)
            self._meshes.clear()
        self.ctx.release()

    @staticmethod
    def _release(entry) -> None:
        for obj in entry:
            if obj is not None:
                obj.release()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(
        self,
        K: np.ndarray,
        objects: list[tuple[object, np.ndarray, np.ndarray]],
        light: Light = Light(),
        tints: list[tuple[float, float, float]] | None = None,
    ) -> RenderOutput:
        """Render ``objects`` — (mesh key, R (3,3), t (3,)) — in one pass with a shared depth test.

        ``R`` is a rotation, or any linear map with a positive determinant (a rotation times a
        scaling: a stretched model); normals follow its inverse transpose."""
        with self.ctx:
            return self._render(K, objects, light, tints)

    def _render(self, K, objects, light: Light, tints) -> RenderOutput:
        K = check_intrinsics(K)
        prog = self.program
        prog["intr"].value = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        prog["skew"].value = K[0, 1]
        prog["size"].value = (self.width, self.height)
        prog["near_far"].value = (self.near, self.far)
        prog["light_dir"].value = tuple(light.direction)
        prog["light_color"].value = tuple(light.color)
        prog["ambient"].value = light.ambient
        prog["diffuse"].value = light.diffuse
        prog["specular"].value = light.specular
        prog["shininess"].value = light.shininess
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        # No back-face culling: CAD meshes often have inconsistent winding or are open; the
        # depth test alone gives the nearest surface.
        self.ctx.disable(self._gl.CULL_FACE)
        self.ctx.enable(self._gl.DEPTH_TEST)
        for i, (key, R, t) in enumerate(objects):
            if key not in self._meshes:
                raise RenderError(f"no mesh uploaded under key {key!r}")
            R = np.asarray(R, dtype=np.float64)
            t = np.asarray(t, dtype=np.float64).reshape(-1)
            if (
                R.shape != (3, 3)
                or t.shape != (3,)
                or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)))
            ):
                raise RenderError(f"object {i}: R must be finite 3×3 and t finite (3,)")
            if not np.linalg.det(R) > 1e-12:
                raise RenderError(f"object {i}: R must have a positive determinant (no mirror, not singular)")
            vao, _, _, texture = self._meshes[key]
            prog["R"].write(R.T.astype(np.float32).tobytes())  # GLSL matrices are column-major
            prog["N"].write(np.linalg.inv(R).astype(np.float32).tobytes())  # (R⁻¹)ᵀ, column-major
            prog["t"].value = tuple(t)
            prog["instance"].value = i + 1
            prog["tint"].value = tuple(tints[i]) if tints is not None else (1.0, 1.0, 1.0)
            prog["use_texture"].value = int(texture is not None)
            (texture or self._white).use(0)
            prog["tex"].value = 0
            vao.render()
        w, h = self.width, self.height
        rgb = np.frombuffer(self.fbo.read(components=3, attachment=0), np.uint8).reshape(h, w, 3)
        depth = np.frombuffer(self.fbo.read(components=1, attachment=1, dtype="f4"), np.float32)
        ids = np.frombuffer(self.fbo.read(components=1, attachment=2, dtype="i4"), np.int32)
        return RenderOutput(rgb.copy(), depth.reshape(h, w).copy(), ids.reshape(h, w).copy())
