"""Baseline `videomesh`: direct 3D reprojection of each input image's depth samples as a mesh.

Per input image the depth samples (all of them: reconstructed, sky and synthesized — the same depth
"ours" warps with, so the comparison isolates the shape-preserving warp) are triangulated by Delaunay
in image space; triangles spanning a depth discontinuity (relative depth range above
`max_relative_depth_step`) or with an image edge longer than `max_edge_fraction` of the image width
are dropped. The vertices are back-projected to 3D and reprojected into the novel view (no warp, no
shape preservation); each selected camera's mesh is rasterised with a z-buffer and textured from its
photo. Cameras are blended per pixel by the angle between the rays to the novel and the input centre
with the same best-two weights as "ours", among the candidates within `depth_tolerance` of the
nearest one (cross-camera visibility).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import Delaunay, QhullError

from proto.package import PackageImage
from render.baselines.common import F64, best_two_blend, pixel_grid, ray_angles, sample_photo, to_frame
from render.baselines.raster import rasterize
from render.types import Frame, RendererState, RenderRequest

log = logging.getLogger(__name__)

MODE = "videomesh"


@dataclass(frozen=True)
class VideoMeshConfig:
    """Parameters of the `videomesh` baseline."""

    max_samples: int = 40000
    """Samples triangulated per image (uniformly subsampled above this, for time)."""
    max_relative_depth_step: float = 0.1
    """A triangle whose (z_max − z_min)/z_min exceeds this spans a depth discontinuity: dropped."""
    max_edge_fraction: float = 0.08
    """A triangle with an image-space edge longer than this fraction of the image width is dropped."""
    depth_tolerance: float = 0.05
    """Cross-camera visibility: a candidate farther than (1 + tol) × the nearest candidate is hidden."""


@dataclass
class SampleMesh:
    """One image's sample mesh: world vertices (V, 3), source pixels (V, 2), faces (F, 3)."""

    vertices: F64
    source_xy: NDArray[np.float32]
    faces: NDArray[np.int32]


def build_sample_mesh(image: PackageImage, config: VideoMeshConfig = VideoMeshConfig()) -> SampleMesh:
    """Delaunay mesh of an image's depth samples with discontinuity-spanning triangles removed."""
    xy = np.asarray(image.sample_xy, np.float64).reshape(-1, 2)
    z = np.asarray(image.sample_depth, np.float64).reshape(-1)
    good = np.isfinite(xy).all(1) & np.isfinite(z) & (z > 0)
    xy, z = xy[good], z[good]
    if len(xy) > config.max_samples:
        pick = np.random.default_rng(0).choice(len(xy), config.max_samples, replace=False)
        xy, z = xy[pick], z[pick]
    # duplicate positions make Qhull fail or produce slivers: keep one sample per position
    _, uniq = np.unique(np.round(xy, 3), axis=0, return_index=True)
    xy, z = xy[np.sort(uniq)], z[np.sort(uniq)]
    empty = SampleMesh(np.zeros((0, 3)), np.zeros((0, 2), np.float32), np.zeros((0, 3), np.int32))
    if len(xy) < 3:
        return empty
    try:
        tri = Delaunay(xy).simplices.astype(np.int64)
    except (QhullError, ValueError):
        return empty  # all samples collinear
    zt = z[tri]
    rel = (zt.max(1) - zt.min(1)) / np.maximum(zt.min(1), 1e-12)
    pt = xy[tri]
    edges = np.stack(
        [
            np.linalg.norm(pt[:, 0] - pt[:, 1], axis=1),
            np.linalg.norm(pt[:, 1] - pt[:, 2], axis=1),
            np.linalg.norm(pt[:, 2] - pt[:, 0], axis=1),
        ],
        1,
    )
    keep = (rel <= config.max_relative_depth_step) & (
        edges.max(1) <= config.max_edge_fraction * image.camera.width
    )
    return SampleMesh(
        vertices=image.camera.backproject(xy, z),
        source_xy=xy.astype(np.float32),
        faces=tri[keep].astype(np.int32),
    )


def _mesh(state: RendererState, i: int, config: VideoMeshConfig) -> SampleMesh:
    cache = state.cache.setdefault(MODE, {})
    if i not in cache:
        cache[i] = build_sample_mesh(state.package.images[i], config)
    mesh: SampleMesh = cache[i]
    return mesh


def render_videomesh(
    state: RendererState, request: RenderRequest, config: VideoMeshConfig = VideoMeshConfig()
) -> Frame:
    """The `videomesh` mode (reference implementation; also used on the GL backend)."""
    t0 = time.perf_counter()
    cam = request.camera
    chosen = state.select_cameras(cam, request.exclude)
    t_sel = time.perf_counter()
    n_px = cam.width * cam.height
    colors = np.zeros((len(chosen), n_px, 3), np.float32)
    depth = np.full((len(chosen), n_px), np.inf)
    n_tri = 0
    for j, i in enumerate(chosen):
        mesh = _mesh(state, i, config)
        if not len(mesh.faces):
            continue
        n_tri += len(mesh.faces)
        uv, zc = cam.project(mesh.vertices)
        r = rasterize(uv, zc, mesh.faces, cam.width, cam.height)
        m = r.covered.ravel()
        src = r.interpolate(mesh.faces, mesh.source_xy).reshape(-1, 2)
        col, inside = sample_photo(state.package.images[i].photo, src[m])
        colors[j, m] = col
        dj = r.depth.ravel().astype(np.float64)
        dj[np.nonzero(m)[0][~inside]] = np.inf
        depth[j] = np.where(m, dj, np.inf)
    t_warp = time.perf_counter()
    zmin = depth.min(0) if len(chosen) else np.full(n_px, np.inf)
    covered_any = np.isfinite(zmin)
    pen = np.full(depth.shape, np.inf)
    if covered_any.any():
        idx = np.nonzero(covered_any)[0]
        # world ray per covered pixel with unit camera z: the point at z-depth d is centre + d · ray
        uv = pixel_grid(cam.width, cam.height)[idx]
        rays = np.column_stack([uv, np.ones(len(uv))]) @ (cam.R.T @ np.linalg.inv(cam.K)).T
        for j, i in enumerate(chosen):
            dj = depth[j, idx]
            vis = np.isfinite(dj) & (dj <= zmin[idx] * (1.0 + config.depth_tolerance))
            if not vis.any():
                continue
            pts = cam.center[None, :] + rays[vis] * dj[vis, None]
            pen[j, idx[vis]] = ray_angles(pts, cam.center, state.package.images[i].camera.center)
    rgb, covered, _ = best_two_blend(colors, pen, state.config.blend_epsilon)
    t_end = time.perf_counter()
    stats = {
        "cameras_used": chosen,
        "n_triangles": n_tri,
        "timings_ms": {
            "select": (t_sel - t0) * 1e3,
            "warp": (t_warp - t_sel) * 1e3,
            "blend": (t_end - t_warp) * 1e3,
        },
    }
    return to_frame(rgb, covered, cam, stats, state.config)
