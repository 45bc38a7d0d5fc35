"""Renderer speed on a real package, against a floor measured in the same run.

    .venv/bin/python tests/bench/bench_render.py /tmp/fountain-build [--frames 40] [--size 800x600]
        [--no-pass-timings]
    .venv/bin/pytest -m bench tests/bench/bench_render.py      # same, asserting the bars

Wall-clock times depend on what else runs on the machine; the process CPU times (all threads,
llvmpipe's rasteriser threads included) are reported beside them as a load-independent measure of the
work. Frame time = `renderer.render()` (GL backend: camera selection, CPU warp ṽ = W·q, the warp pass, the
blend pass, hole filling when holes remain, read-back) + RGB→BGR + `cv2.imencode(".jpg", q=85)`.

Floor = the same triangles (this frame's warped vertex buffers, uploaded again) drawn into the same
layer targets with a pass-through shader (position only, constant colour, no depth test, no
texture), plus one full-screen pass with 4 texture lookups, plus the read-back and the same JPEG
encode: what any renderer drawing these triangles must pay. Bars (issue 4): median frame ≤ 50 ms
at 800×600 and ≤ 1.5 × the median floor.

The package is built with `.venv/bin/ibr build ../shared/datasets/fountain-P11/images /tmp/fountain-build`.
Poses: a path through the input cameras (interpolated centre and orientation between consecutive
photos, with a sideways offset of a tenth of the baseline), output intrinsics = the first photo's
focal length with the principal point at the centre of the output.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import moderngl
import numpy as np
import pytest

from proto.cameras import Camera, matrix_to_quat
from proto.package import Package, read_package

DEFAULT_PACKAGE = os.environ.get("IBR_BENCH_PACKAGE", "/tmp/fountain-build")

PASSTHROUGH_VS = """#version 330
uniform vec2 out_size;
in vec2 in_pos;
in float in_z;
void main() {
    gl_Position = in_z > 0.0 ? vec4(2.0 * (in_pos + 0.5) / out_size - 1.0, 0.0, 1.0)
                             : vec4(2.0, 2.0, 2.0, 1.0);
}
"""
PASSTHROUGH_FS = """#version 330
layout(location = 0) out vec4 color;
void main() { color = vec4(1.0); }
"""
FULLSCREEN_FS = """#version 330
uniform usampler2D t0, t1, t2, t3;  // the renderer's RG32UI camera layers
layout(location = 0) out vec4 color;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    uvec4 s = texelFetch(t0, p, 0) + texelFetch(t1, p, 0) + texelFetch(t2, p, 0) + texelFetch(t3, p, 0);
    color = vec4(s & 255u) / 1020.0;
}
"""


def path_poses(package: Package, n: int, width: int, height: int) -> list[Camera]:
    """`n` novel cameras along the capture path (see the module docstring)."""
    cams = [im.camera for im in package.images]
    f = float(cams[0].K[0, 0])
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    out = []
    for k in range(n):
        s = (len(cams) - 1) * k / max(n - 1, 1)
        i = min(int(s), len(cams) - 2)
        a = s - i
        ci, cj = cams[i], cams[i + 1]
        q1, q2 = matrix_to_quat(ci.R.T), matrix_to_quat(cj.R.T)
        if np.dot(q1, q2) < 0:
            q2 = -q2
        c = (1 - a) * ci.center + a * cj.center
        side = ci.R[0] * 0.1 * np.linalg.norm(cj.center - ci.center) * np.sin(2 * np.pi * k / 7)
        out.append(Camera.from_pose(K, c + side, (1 - a) * q1 + a * q2, width, height))
    return out


def encode(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return buf.tobytes()


class Floor:
    """The pass-through floor on the renderer's own buffers and targets."""

    def __init__(self, renderer: Any) -> None:
        from render.gl.context import gl_lock
        from render.gl.passes import shader_source

        self.r = renderer
        self.gl = renderer.state.gl
        with gl_lock() as ctx:
            self.ctx = ctx
            self.prog = ctx.program(vertex_shader=PASSTHROUGH_VS, fragment_shader=PASSTHROUGH_FS)
            self.fs = ctx.program(
                vertex_shader=shader_source("fullscreen.vert"), fragment_shader=FULLSCREEN_FS
            )
            for k in range(4):
                self.fs[f"t{k}"].value = k  # type: ignore[union-attr]
            self.fs_vao = ctx.vertex_array(self.fs, [])
            self.vaos = {}
            for i in range(len(renderer.state.package.images)):
                b = self.gl.image_buffers(i)
                self.vaos[i] = ctx.vertex_array(
                    self.prog,
                    [(b.dynamic, "2f 1f", "in_pos", "in_z")],
                    index_buffer=b.index,
                    index_element_size=4,
                )

    def frame(self, camera: Camera) -> float:
        """Draw this pose's triangles with the floor; returns its wall time in ms (JPEG included, the CPU
        warp that produced the vertices excluded)."""
        from render.engine import RenderRequest
        from render.gl.context import gl_lock
        from render.warp_geometry import warp_selected

        state = self.r.state
        cams, warped, _ = warp_selected(state, RenderRequest(camera=camera), False)
        W, H = camera.width, camera.height
        with gl_lock() as ctx:
            targets = self.gl.targets(W, H)
            t0 = time.perf_counter()
            self.prog["out_size"].value = (float(W), float(H))  # type: ignore[union-attr]
            ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
            for k, (i, w) in enumerate(zip(cams[:4], warped[:4], strict=True)):
                buf = self.gl.image_buffers(i)
                data = np.empty((buf.n_vertices, 3), np.float32)
                data[:, 0:2] = w.positions
                data[:, 2] = w.vertex_depth
                buf.dynamic.write(data.tobytes())
                layer = targets.layers[k]
                layer.fbo.use()
                layer.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                self.vaos[i].render(moderngl.TRIANGLES)
            for k in range(4):
                targets.layers[min(k, len(targets.layers) - 1)].color.use(k)
            targets.final_fbo.use()
            self.fs_vao.render(moderngl.TRIANGLES, vertices=3)
            raw = targets.final_fbo.read(components=3, alignment=1)
            rgb = np.frombuffer(raw, np.uint8).reshape(H, W, 3)
            encode(rgb)
            return (time.perf_counter() - t0) * 1e3


def run(package_path: str, frames: int, width: int, height: int, pass_timings: bool = True) -> dict[str, Any]:
    from render.engine import RenderConfig, RenderRequest, create_renderer

    package = read_package(package_path)
    t0 = time.perf_counter()
    renderer = create_renderer(package, backend="gl", config=RenderConfig(gl_pass_timings=pass_timings))
    create_s = time.perf_counter() - t0
    floor = Floor(renderer)
    poses = path_poses(package, frames, width, height)
    totals, floors, passes, tris, holes, cpu, cpu_floor = [], [], [], [], [], [], []
    for cam in poses:
        t, c = time.perf_counter(), time.process_time()
        frame = renderer.render(RenderRequest(camera=cam))
        jpeg = encode(frame.rgb)
        totals.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        passes.append(frame.stats["timings_ms"])
        tris.append(frame.stats["n_triangles"])
        holes.append(frame.stats["hole_fraction"])
        c = time.process_time()
        floors.append(floor.frame(cam))
        cpu_floor.append((time.process_time() - c) * 1e3)
        assert jpeg and "error" not in frame.stats, frame.stats.get("error")
    keys = sorted(passes[0])
    result = {
        "package": package_path,
        "size": f"{width}x{height}",
        "gl_pass_timings": pass_timings,
        "frames": frames,
        "create_renderer_s": round(create_s, 2),
        "median_frame_ms_with_jpeg": round(statistics.median(totals), 1),
        "median_floor_ms_with_jpeg": round(statistics.median(floors), 1),
        "ratio": round(statistics.median(totals) / statistics.median(floors), 2),
        "median_cpu_ms_all_threads": round(statistics.median(cpu), 1),
        "median_floor_cpu_ms_all_threads": round(statistics.median(cpu_floor), 1),
        "cpu_ratio": round(statistics.median(cpu) / statistics.median(cpu_floor), 2),
        "median_pass_ms": {k: round(statistics.median(p.get(k, 0.0) for p in passes), 1) for k in keys},
        "median_triangles": int(statistics.median(tris)),
        "median_hole_fraction": round(float(statistics.median(holes)), 4),
        "load_average": os.getloadavg()[0],
    }
    renderer.close()
    return result


@pytest.mark.bench
def test_render_speed_bars() -> None:
    if not (Path(DEFAULT_PACKAGE) / "manifest.json").exists():
        pytest.skip(f"no package at {DEFAULT_PACKAGE}: build it with `ibr build ... {DEFAULT_PACKAGE}`")
    res = run(DEFAULT_PACKAGE, 30, 800, 600)
    print(json.dumps(res, indent=1))
    assert res["median_frame_ms_with_jpeg"] <= 50.0
    assert res["ratio"] <= 1.5


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("package", nargs="?", default=DEFAULT_PACKAGE)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--no-pass-timings", action="store_true", help="let the CPU submit ahead of the GPU")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    print(json.dumps(run(args.package, args.frames, w, h, not args.no_pass_timings), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
