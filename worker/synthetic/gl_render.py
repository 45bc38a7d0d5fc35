"""Ground-truth renderer of a synthetic `Scene` with moderngl (standalone EGL context; llvmpipe on CPU).

One pass draws colour, linear depth (z_cam, metres) and the semantic class into three float targets,
so the three are exactly consistent. The projection reproduces the pinhole model of
`proto.cameras.Camera` including its pixel-centre convention (centre of the top-left pixel at (0, 0)):
pixel row v is written to framebuffer row v, so a read-back needs no flip.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import moderngl
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from worker.synthetic.scene import Scene

log = logging.getLogger(__name__)

NEAR, FAR = 0.05, 1000.0  # clip planes (metres); the scene spans a few tens of metres

_GEOMETRY_VS = """
#version 330
uniform mat4 u_view;   // world -> camera (OpenCV axes)
uniform mat4 u_proj;   // camera -> clip, built from K
in vec3 in_pos; in vec3 in_normal; in vec2 in_uv; in vec3 in_tint;
out vec2 v_uv; out vec3 v_tint; out vec3 v_normal; out float v_z;
void main() {
    vec4 pc = u_view * vec4(in_pos, 1.0);
    v_z = pc.z; v_uv = in_uv; v_tint = in_tint; v_normal = in_normal;
    gl_Position = u_proj * pc;
}
"""

_GEOMETRY_FS = """
#version 330
uniform sampler2D u_tex;
uniform float u_class;
uniform bool u_alpha_test;   // leaves: cut-out and lit from both sides
uniform vec3 u_sun;
in vec2 v_uv; in vec3 v_tint; in vec3 v_normal; in float v_z;
layout(location = 0) out vec4 o_colour;
layout(location = 1) out vec2 o_depth_class;
void main() {
    vec4 c = texture(u_tex, v_uv);
    if (u_alpha_test && c.a < 0.5) discard;
    float d = dot(normalize(v_normal), u_sun);
    float lambert = u_alpha_test ? abs(d) : max(d, 0.0);
    o_colour = vec4(c.rgb * v_tint * (0.55 + 0.6 * lambert), 1.0);
    o_depth_class = vec2(v_z, u_class);
}
"""

_SKY_VS = """
#version 330
in vec2 in_ndc;
void main() { gl_Position = vec4(in_ndc, 0.0, 1.0); }
"""

_SKY_FS = """
#version 330
uniform mat3 u_ray;  // R^T K^-1: pixel (u, v, 1) -> world ray
layout(location = 0) out vec4 o_colour;
layout(location = 1) out vec2 o_depth_class;
float hash(vec2 p) { return fract(sin(dot(p, vec2(127.1, 311.7))) * 43758.5453); }
float vnoise(vec2 p) {
    vec2 i = floor(p), f = fract(p);
    vec2 s = f * f * (3.0 - 2.0 * f);
    return mix(mix(hash(i), hash(i + vec2(1, 0)), s.x),
               mix(hash(i + vec2(0, 1)), hash(i + vec2(1, 1)), s.x), s.y);
}
float fbm(vec2 p) {
    float a = 0.5, t = 0.0;
    for (int k = 0; k < 5; ++k) { t += a * vnoise(p); p *= 2.03; a *= 0.5; }
    return t;
}
void main() {
    vec3 ray = u_ray * vec3(gl_FragCoord.x - 0.5, gl_FragCoord.y - 0.5, 1.0);
    vec3 dir = normalize(ray);
    float e = dir.z;
    vec3 col = mix(vec3(0.80, 0.86, 0.93), vec3(0.32, 0.52, 0.86), smoothstep(0.0, 0.7, e));
    if (e > 0.02) {
        vec2 p = dir.xy / dir.z * 2.5;   // clouds on a plane far above: consistent across views
        float cloud = smoothstep(0.48, 0.78, fbm(p));
        vec3 white = vec3(0.96, 0.96, 0.97) * (0.85 + 0.15 * fbm(p * 3.0));
        col = mix(col, white, cloud * smoothstep(0.02, 0.15, e));
    }
    o_colour = vec4(col, 1.0);
    o_depth_class = vec2(0.0, 0.0);
}
"""


def projection_from_K(
    K: NDArray[np.float64], width: int, height: int, near: float = NEAR, far: float = FAR
) -> NDArray[np.float64]:
    """4×4 camera(OpenCV)→clip matrix for intrinsics K at (width, height), pixel centres at integers.

    Pixel (u, v) lands at NDC ((2u + 1)/W − 1, (2v + 1)/H − 1): row v goes to framebuffer row v.
    """
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    a, b = (far + near) / (far - near), -2.0 * far * near / (far - near)
    return np.array(
        [
            [2 * fx / width, 2 * s / width, 2 * (cx + 0.5) / width - 1, 0],
            [0, 2 * fy / height, 2 * (cy + 0.5) / height - 1, 0],
            [0, 0, a, b],
            [0, 0, 1, 0],
        ]
    )


def view_matrix(camera: Camera) -> NDArray[np.float64]:
    """4×4 world→camera matrix [R t; 0 1]."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = camera.R, camera.t
    return M


def _mat_bytes(M: NDArray[np.float64]) -> bytes:
    """A matrix as GLSL expects it (column-major float32)."""
    return np.ascontiguousarray(M.T, dtype=np.float32).tobytes()


@dataclass
class RenderedView:
    """One rendered view at the render resolution: colour (H, W, 3) float32 in [0, 1] (linear shading of
    sRGB-like texture values), depth (H, W) float32 z_cam in metres (0 where nothing was drawn), classes
    (H, W) uint8 semantic ids."""

    colour: NDArray[np.float32]
    depth: NDArray[np.float32]
    classes: NDArray[np.uint8]


class SceneRenderer:
    """Holds the GL objects of one scene; `render(camera)` draws it for a camera of the given size."""

    def __init__(
        self,
        ctx: Any,
        scene: Scene,
        width: int,
        height: int,
        *,
        sky: bool,
        background: tuple[float, float, float] = (0.5, 0.5, 0.5),
    ) -> None:
        self.ctx, self.width, self.height, self.sky, self.background = ctx, width, height, sky, background
        self._prog = ctx.program(vertex_shader=_GEOMETRY_VS, fragment_shader=_GEOMETRY_FS)
        self._sky_prog = ctx.program(vertex_shader=_SKY_VS, fragment_shader=_SKY_FS)
        # Anisotropic filtering only for the ground (seen at grazing angles, never edge-on): llvmpipe's
        # anisotropic path stalls for minutes on edge-on triangles (leaves, side walls).
        self._textures = {
            name: self._upload(img, anisotropy=2.0 if name == "ground" else 1.0)
            for name, img in scene.textures.items()
        }
        self._draws = []
        for batch in scene.batches:
            vbo = ctx.buffer(np.ascontiguousarray(batch.vertices, np.float32).tobytes())
            ibo = ctx.buffer(np.ascontiguousarray(batch.indices, np.uint32).tobytes())
            vao = ctx.vertex_array(
                self._prog,
                [(vbo, "3f 3f 2f 3f", "in_pos", "in_normal", "in_uv", "in_tint")],
                index_buffer=ibo,
                index_element_size=4,
            )
            self._draws.append((vao, batch))
        tri = np.array([-1, -1, 3, -1, -1, 3], np.float32)
        self._sky_vao = ctx.vertex_array(self._sky_prog, [(ctx.buffer(tri.tobytes()), "2f", "in_ndc")])
        self._prog["u_sun"].value = tuple(float(v) for v in scene.sun / np.linalg.norm(scene.sun))
        size = (width, height)
        # colour in RGBA8 (llvmpipe's fast path; the 2×2 average before the final rounding keeps ~1/4-level
        # precision) and (z_cam, class) in one RG32F target: two read-backs per view. Each target also
        # gets a framebuffer of its own so it can be cleared to its own value.
        self._targets = [ctx.texture(size, 4, dtype="f1"), ctx.texture(size, 2, dtype="f4")]
        self._depth_rb = ctx.depth_renderbuffer(size)
        self._fbo = ctx.framebuffer(color_attachments=self._targets, depth_attachment=self._depth_rb)
        self._fbo_colour = ctx.framebuffer(
            color_attachments=[self._targets[0]], depth_attachment=self._depth_rb
        )
        self._fbo_dc = ctx.framebuffer(color_attachments=[self._targets[1]])

    def _upload(self, img: NDArray[np.float32], anisotropy: float) -> Any:
        """float [0, 1] (h, w, 3|4) texture (row 0 = v 0) → mipmapped RGBA8 GL texture."""
        h, w = img.shape[:2]
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., : img.shape[2]] = img
        tex = self.ctx.texture((w, h), 4, (np.clip(rgba, 0, 1) * 255 + 0.5).astype(np.uint8).tobytes())
        tex.build_mipmaps()
        tex.filter = (self.ctx.LINEAR_MIPMAP_LINEAR, self.ctx.LINEAR)
        tex.repeat_x = tex.repeat_y = False
        tex.anisotropy = anisotropy
        return tex

    def render(self, camera: Camera) -> RenderedView:
        """Draw the scene seen by `camera` (its size must be the renderer's)."""
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(
                f"camera is {camera.width}×{camera.height}, renderer is {self.width}×{self.height}"
            )
        ctx = self.ctx
        ctx.viewport = (0, 0, self.width, self.height)
        self._fbo_colour.clear(*self.background, 1.0, depth=1.0)
        self._fbo_dc.clear(0.0, 0.0, 0.0, 0.0)  # depth 0, class 0 where nothing is drawn
        self._fbo.use()
        if self.sky:
            ctx.disable(ctx.DEPTH_TEST)
            self._sky_prog["u_ray"].write(_mat_bytes(camera.R.T @ np.linalg.inv(camera.K)))
            self._sky_vao.render()
        ctx.enable(ctx.DEPTH_TEST)
        ctx.disable(ctx.CULL_FACE)
        self._prog["u_view"].write(_mat_bytes(view_matrix(camera)))
        self._prog["u_proj"].write(_mat_bytes(projection_from_K(camera.K, self.width, self.height)))
        for vao, batch in self._draws:
            self._textures[batch.texture].use(0)
            self._prog["u_tex"].value = 0
            self._prog["u_class"].value = float(batch.class_id)
            self._prog["u_alpha_test"].value = batch.alpha_test
            vao.render()
        h, w = self.height, self.width
        colour = np.frombuffer(self._fbo.read(components=3, attachment=0, dtype="f1"), np.uint8)
        dc = np.frombuffer(self._fbo.read(components=2, attachment=1, dtype="f4"), np.float32).reshape(
            h, w, 2
        )
        return RenderedView(
            colour=colour.reshape(h, w, 3).astype(np.float32) * np.float32(1.0 / 255.0),
            depth=dc[..., 0].copy(),
            classes=np.rint(dc[..., 1]).astype(np.uint8),
        )

    def release(self) -> None:
        """Free the GL objects (the context stays with the caller)."""
        for vao, _ in self._draws:
            vao.release()
        for t in list(self._textures.values()) + self._targets:
            t.release()
        self._depth_rb.release()
        for fbo in (self._fbo, self._fbo_colour, self._fbo_dc):
            fbo.release()
        self._sky_vao.release()
        self._prog.release()
        self._sky_prog.release()


def downsample(view: RenderedView, factor: int) -> RenderedView:
    """Area-average colour over factor×factor blocks; depth and class from the block's nearest sample.

    Depth is never averaged across a discontinuity: each output pixel takes the sub-sample with the
    smallest positive depth (foreground wins at edges), and its class from that same sub-sample, so
    depth and semantics stay consistent. A block with no geometry (all depth 0) stays 0 / class 0.
    """
    if factor == 1:
        return view
    H, W = view.depth.shape[0] // factor, view.depth.shape[1] // factor
    colour = cv2.resize(view.colour[: H * factor, : W * factor], (W, H), interpolation=cv2.INTER_AREA)

    def blocks(a: NDArray[Any]) -> NDArray[Any]:
        return (
            a[: H * factor, : W * factor]
            .reshape(H, factor, W, factor)
            .transpose(0, 2, 1, 3)
            .reshape(H, W, -1)
        )

    d, c = blocks(view.depth), blocks(view.classes)
    dd = np.where(d > 0, d, np.inf)
    pick = np.argmin(dd, axis=2)[..., None]
    depth = np.take_along_axis(d, pick, axis=2)[..., 0]
    classes = np.take_along_axis(c, pick, axis=2)[..., 0]
    return RenderedView(
        colour=colour.astype(np.float32), depth=depth.astype(np.float32), classes=classes.astype(np.uint8)
    )


def create_context() -> Any:
    """A standalone moderngl context on EGL (works headless; Mesa llvmpipe without a GPU)."""
    try:
        return moderngl.create_context(standalone=True, backend="egl")  # type: ignore[arg-type]
    except Exception as e:  # moderngl raises plain Exception subclasses from the loader
        raise RuntimeError(
            f"could not create a headless OpenGL context via EGL ({e}); "
            "install Mesa's EGL (libegl1, libgl1-mesa-dri) or run where a GPU driver is present"
        ) from e
