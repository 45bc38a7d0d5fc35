"""`nearest` on the GL backend: the two plane homographies evaluated per fragment in one full-screen pass.

Same model as render.baselines.nearest (planes, camera choice, distance cross-fade, validity)
— only the per-pixel work moves to a fragment shader on the shared context; the hole fill and the
stats are the reference's (`to_frame`). Listed in render.modes for backend "gl" (the engine holds the GL
lock).
"""

from __future__ import annotations

import time
from typing import Any

import moderngl
import numpy as np

from render.baselines.common import to_frame
from render.baselines.nearest import MODE, NearestConfig, _planes, nearest_two, plane_homography
from render.gl.passes import set_uniform, write_uniform
from render.types import Frame, RendererState, RenderRequest

_VERT = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""

_FRAG = """
#version 330
uniform sampler2D photo0;
uniform sampler2D photo1;
uniform mat3 H0;   // novel pixel (x, y, 1) -> source pixel, column-major upload of the row-major matrix
uniform mat3 H1;
uniform vec3 a0; uniform vec3 b0; uniform vec3 a1; uniform vec3 b1;
uniform vec2 size0; uniform vec2 size1;
uniform float w0;  // cross-fade weight of layer 0 (layer 1 gets 1 - w0)
uniform int n_layers;
out vec4 color;

bool sample_layer(sampler2D photo, mat3 H, vec3 a, vec3 b, vec2 size, vec3 p, out vec3 rgb) {
    rgb = vec3(0.0);
    if (dot(a, p) <= 0.0 || dot(b, p) <= 0.0) return false;
    vec3 q = H * p;
    vec2 s = q.xy / q.z;
    if (any(lessThan(s, vec2(-0.5))) || any(greaterThan(s, size - 0.5))) return false;
    rgb = texture(photo, (s + 0.5) / size).rgb;
    return true;
}

void main() {
    // pixel centres at integers; framebuffer row r is image row r (read back without flipping)
    vec3 p = vec3(gl_FragCoord.xy - 0.5, 1.0);
    vec3 c0, c1;
    bool v0 = n_layers > 0 && sample_layer(photo0, H0, a0, b0, size0, p, c0);
    bool v1 = n_layers > 1 && sample_layer(photo1, H1, a1, b1, size1, p, c1);
    float k0 = v0 ? (v1 ? w0 : 1.0) : 0.0;
    float k1 = v1 ? (v0 ? 1.0 - w0 : 1.0) : 0.0;
    color = vec4(k0 * c0 + k1 * c1, (v0 || v1) ? 1.0 : 0.0);
}
"""


def _program(state: RendererState) -> tuple[moderngl.Program, moderngl.VertexArray]:
    cache: dict[str, Any] = state.cache.setdefault(MODE + ".gl", {})
    if "prog" not in cache:
        ctx = state.gl.ctx
        prog = ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
        vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())
        cache["prog"], cache["vao"] = prog, ctx.vertex_array(prog, [(vbo, "2f", "in_pos")])
        cache["vbo"] = vbo
    return cache["prog"], cache["vao"]


def render_nearest_gl(
    state: RendererState, request: RenderRequest, config: NearestConfig = NearestConfig()
) -> Frame:
    """The `nearest` mode on the GL backend."""
    t0 = time.perf_counter()
    cam = request.camera
    images = state.package.images
    planes = _planes(state, config)
    chosen, d = nearest_two(images, cam, request.exclude)
    layers = []
    for i in chosen:
        hom = plane_homography(cam, images[i].camera, planes[i])
        if hom is not None:
            layers.append((i, *hom))
    w0 = 1.0 if len(d) < 2 or d.sum() <= 1e-12 else float(d[1] / d.sum())
    if len(layers) == 1 and len(chosen) == 2 and layers[0][0] != chosen[0]:
        w0 = 1.0
    prog, vao = _program(state)
    ctx = state.gl.ctx
    for k, (i, H, a, b) in enumerate(layers):
        tex = state.gl.image_textures(i).photo
        tex.use(location=k)
        set_uniform(prog, f"photo{k}", k)
        write_uniform(prog, f"H{k}", np.ascontiguousarray(H.T, np.float32).tobytes())
        set_uniform(prog, f"a{k}", tuple(float(x) for x in a))
        set_uniform(prog, f"b{k}", tuple(float(x) for x in b))
        set_uniform(prog, f"size{k}", (float(images[i].camera.width), float(images[i].camera.height)))
    set_uniform(prog, "w0", w0)
    set_uniform(prog, "n_layers", len(layers))
    out = ctx.texture((cam.width, cam.height), 4, dtype="f4")
    fbo = ctx.framebuffer(color_attachments=[out])
    try:
        fbo.use()
        ctx.viewport = (0, 0, cam.width, cam.height)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render(moderngl.TRIANGLES, vertices=3)
        data = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(cam.height, cam.width, 4)
    finally:
        fbo.release()
        out.release()
    t1 = time.perf_counter()
    stats = {"cameras_used": chosen, "n_triangles": 1, "timings_ms": {"warp": (t1 - t0) * 1e3}}
    frame = to_frame(data[:, :, :3].copy(), data[:, :, 3] > 0.5, cam, stats, state.config)
    frame.stats["implementation"] = "gl"
    return frame
