"""Where the warp pass's time goes: the same frame's triangles drawn with variants of warp.frag.

    .venv/bin/python tests/bench/profile_warp_shader.py /tmp/fountain-build [--poses 5] [--reps 4]

For each of `--poses` poses of the bench path (tests/bench/bench_render.py, 800×600), the 4 selected
images' vertex buffers are written once; then every variant draws the 4 layers (clear + one draw per
layer, `ctx.finish()` before and after) `--reps` times, interleaved so that load changes hit all
variants alike. Printed: min and median process CPU ms (all threads) per 4-layer warp pass. Variants
(each removes one part of the real shader; only "full" computes the right image):
full · no_fragdepth (depth from the interpolated position: early depth test) · no_matte (no matte
fetch, nothing discarded) · no_photo (constant colour instead of the bilinear photo sample) ·
const (constant output, no texture, no discard, no gl_FragDepth) · photo_only (the least a textured
renderer must do: the bilinear photo sample, depth from the vertex shader, early depth test; no
matte) · floor (the bench_render.py floor's pass-through: no depth test, constant colour). Wall ms
(min, median) are printed beside the CPU ms: photo_only − floor is a lower bound on what texturing
these triangles costs on this machine, whatever the rest of the renderer does.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import moderngl
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_render import DEFAULT_PACKAGE, PASSTHROUGH_FS, PASSTHROUGH_VS, path_poses  # noqa: E402

from proto.package import read_package  # noqa: E402


def variants(fs: str) -> dict[str, str]:
    """Fragment shader variants of warp.frag (see the module docstring)."""
    matte = "ivec4 m = texelFetch(matte, t, 0);"
    depth = "gl_FragDepth = 1.0 - near / z;"
    photo = "texture(photo, (v_uv + 0.5) / src_size).rgb"
    for s in (matte, depth, photo):
        if s not in fs:
            raise RuntimeError(f"warp.frag changed: {s!r} not found; update the variants")
    const = (
        "#version 330\nlayout(location = 0) out uvec2 out_layer;\n"
        "void main() { out_layer = uvec2(0xFFFFFFFFu, 0x3F800000u); }\n"
    )
    return {
        "full": fs,
        "no_fragdepth": fs.replace(depth, ""),
        "no_matte": fs.replace(matte, "ivec4 m = ivec4(v_sp);"),
        "no_photo": fs.replace(photo, "vec3(0.5)"),
        "const": const,
        "photo_only": fs.replace(depth, "").replace(matte, "ivec4 m = ivec4(v_sp);"),
        "floor": PASSTHROUGH_FS,
    }


def vertex_shader(vs: str, name: str) -> str:
    """The vertex shader of a variant: photo_only takes its depth from the vertex (early depth test);
    floor is bench_render.py's pass-through."""
    if name == "floor":
        return PASSTHROUGH_VS
    if name != "photo_only":
        return vs
    pos = "gl_Position = vec4(2.0 * (in_pos + 0.5) / out_size - 1.0, 0.0, 1.0);"
    if pos not in vs:
        raise RuntimeError("warp.vert changed: update vertex_shader()")
    return vs.replace("uniform vec2 out_size;", "uniform vec2 out_size;\nuniform float near;").replace(
        pos, "gl_Position = vec4(2.0 * (in_pos + 0.5) / out_size - 1.0, 1.0 - 2.0 * near / in_z, 1.0);"
    )


def run(package_path: str, n_poses: int, reps: int) -> dict[str, object]:
    from render.engine import RenderRequest, create_renderer
    from render.gl.context import gl_lock
    from render.gl.passes import shader_source
    from render.warp_geometry import warp_selected

    package = read_package(package_path)
    renderer = create_renderer(package, backend="gl")
    state, gl = renderer.state, renderer.state.gl
    poses = path_poses(package, n_poses + 2, 800, 600)[1:-1]
    vs = shader_source("warp.vert")
    out: dict[str, list[float]] = {}
    wall: dict[str, list[float]] = {}
    with gl_lock() as ctx:
        progs = {}
        for name, fs in variants(shader_source("warp.frag")).items():
            prog = ctx.program(vertex_shader=vertex_shader(vs, name), fragment_shader=fs)
            vaos = {}
            for i in range(len(package.images)):
                b = gl.image_buffers(i)
                vaos[i] = ctx.vertex_array(
                    prog,
                    [(b.static, "2f 3f", "in_uv", "in_info"), (b.dynamic, "2f 1f", "in_pos", "in_z")],
                    index_buffer=b.index,
                    index_element_size=4,
                    skip_errors=True,
                )
            progs[name] = (prog, vaos)
        targets = gl.targets(800, 600)
        near = state.config.near_fraction * state.scene_depth
        for cam in poses:
            cams, warped, _ = warp_selected(state, RenderRequest(camera=cam), False)
            for i, w in zip(cams[:4], warped[:4], strict=True):
                b = gl.image_buffers(i)
                data = np.empty((b.n_vertices, 3), np.float32)
                data[:, :2] = w.positions
                data[:, 2] = w.vertex_depth
                b.dynamic.write(data.tobytes())
            for _ in range(reps):
                for name, (prog, vaos) in progs.items():
                    for u, val in (("out_size", (800.0, 600.0)), ("near", near), ("push", 0.02),
                                   ("photo", 0), ("matte", 1)):
                        if u in prog:
                            prog[u].value = val  # type: ignore[union-attr]
                    if name == "floor":
                        ctx.disable(moderngl.DEPTH_TEST)
                    else:
                        ctx.enable(moderngl.DEPTH_TEST)
                    ctx.disable(moderngl.BLEND)
                    ctx.depth_func = "<"
                    ctx.finish()
                    c0, w0 = time.process_time(), time.perf_counter()
                    for k, i in enumerate(cams[:4]):
                        layer = targets.layers[k]
                        layer.fbo.use()
                        layer.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                        tex = gl.image_textures(i)
                        tex.photo.use(0)
                        tex.matte.use(1)
                        if "src_size" in prog:
                            prog["src_size"].value = (float(tex.size[0]), float(tex.size[1]))  # type: ignore[union-attr]
                        vaos[i].render(moderngl.TRIANGLES)
                    ctx.finish()
                    out.setdefault(name, []).append((time.process_time() - c0) * 1e3)
                    wall.setdefault(name, []).append((time.perf_counter() - w0) * 1e3)
    renderer.close()
    return {
        "package": package_path,
        "poses": n_poses,
        "reps": reps,
        "cpu_ms_min": {k: round(min(v), 1) for k, v in out.items()},
        "cpu_ms_median": {k: round(statistics.median(v), 1) for k, v in out.items()},
        "wall_ms_min": {k: round(min(v), 1) for k, v in wall.items()},
        "wall_ms_median": {k: round(statistics.median(v), 1) for k, v in wall.items()},
        "load_average": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("package", nargs="?", default=DEFAULT_PACKAGE)
    ap.add_argument("--poses", type=int, default=5)
    ap.add_argument("--reps", type=int, default=4)
    args = ap.parse_args(argv)
    print(json.dumps(run(args.package, args.poses, args.reps), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
