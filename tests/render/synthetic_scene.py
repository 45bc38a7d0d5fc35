"""A small synthetic scene with ground truth, packaged exactly as the worker would (for render tests).

Two textured fronto-parallel rectangles (a façade at z = 6 and a panel in front of it at z = 4) seen
by a row of input cameras at z = 0 looking along +z. Photos, labels (10 px blocks split at the depth
edge), depth samples and the warp operators (least squares: 4·data + 1·similarity, solved with a
pseudo-inverse) are computed here from the geometry, so a render can be compared with the analytic
image of the same scene from any viewpoint.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera, look_at
from proto.package import SOURCE_MVS, SOURCE_SYNTH, SP_FILLED, SP_TARGET, Package, PackageImage

FG_Z, BG_Z = 4.0, 6.0
FG_HALF = (0.8, 0.6)
BG_HALF = (8.0, 6.0)
BLOCK = 10
CELL = 4.0


def texture(x: NDArray[np.float64], y: NDArray[np.float64], fg: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(N, 3) colour in [0, 1] at world (x, y) on the foreground (fg) or background plane; smooth."""
    bg_c = np.stack(
        [
            0.5 + 0.35 * np.sin(3.1 * x) * np.cos(2.3 * y),
            0.45 + 0.3 * np.sin(1.7 * x + 2.2 * y),
            0.5 + 0.3 * np.cos(2.9 * y - 0.7 * x),
        ],
        -1,
    )
    fg_c = np.stack(
        [0.85 + 0.1 * np.sin(9.0 * x), 0.25 + 0.15 * np.cos(7.0 * y), 0.2 + 0.1 * np.sin(5 * (x + y))], -1
    )
    return np.where(fg[:, None], fg_c, bg_c)


def intrinsics(width: int = 160, height: int = 120, f: float = 100.0) -> NDArray[np.float64]:
    return np.array(
        [[f * width / 160, 0, (width - 1) / 2], [0, f * width / 160, (height - 1) / 2], [0, 0, 1.0]]
    )


def trace(
    camera: Camera,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Analytic image of the scene: (H, W, 3) colour, (H, W) z-depth, (H, W) foreground, (H, W) hit."""
    H, W = camera.height, camera.width
    ys, xs = np.mgrid[0:H, 0:W]
    uv = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    d = camera.pixel_rays(uv)
    c = camera.center
    best_s = np.full(len(uv), np.inf)
    fg = np.zeros(len(uv), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for z_plane, half, is_fg in ((BG_Z, BG_HALF, False), (FG_Z, FG_HALF, True)):
            s = (z_plane - c[2]) / d[:, 2]
            p = c[None, :] + s[:, None] * d
            hit = (s > 0) & (np.abs(p[:, 0]) <= half[0]) & (np.abs(p[:, 1]) <= half[1]) & (s < best_s)
            best_s = np.where(hit, s, best_s)
            fg = np.where(hit, is_fg, fg)
    hit = np.isfinite(best_s)
    P = c[None, :] + np.where(hit, best_s, 0)[:, None] * d
    col = np.where(hit[:, None], texture(P[:, 0], P[:, 1], fg), 0.0)
    z = np.where(hit, camera.world_to_camera(P)[:, 2], 0.0)
    return col.reshape(H, W, 3), z.reshape(H, W), fg.reshape(H, W), hit.reshape(H, W)


def grid_operator(
    rest_origin: NDArray[np.float64],
    nx: int,
    ny: int,
    cell: float,
    sample_xy: NDArray[np.float64],
    wp: float = 4.0,
    ws: float = 1.0,
) -> NDArray[np.complex128]:
    """(nx·ny, n_s) W minimising wp‖B v − q‖² + ws Σ_triangles |v3 − v1 − a (v2 − v1)|² (a from the rest
    grid) over complex vertex positions v, for q the sample positions: v = W q."""
    n_v = nx * ny
    rest = np.array(
        [rest_origin[0] + cell * (i % nx) + 1j * (rest_origin[1] + cell * (i // nx)) for i in range(n_v)]
    )
    B = np.zeros((len(sample_xy), n_v))
    for k, (x, y) in enumerate(sample_xy):
        gx, gy = (x - rest_origin[0]) / cell, (y - rest_origin[1]) / cell
        ix, iy = min(int(np.floor(gx)), nx - 2), min(int(np.floor(gy)), ny - 2)
        fx, fy = gx - ix, gy - iy
        for dx, dy, w in (
            (0, 0, (1 - fx) * (1 - fy)),
            (1, 0, fx * (1 - fy)),
            (0, 1, (1 - fx) * fy),
            (1, 1, fx * fy),
        ):
            B[k, (iy + dy) * nx + ix + dx] += w
    rows = []
    for iy in range(ny - 1):
        for ix in range(nx - 1):
            a, b = iy * nx + ix, iy * nx + ix + 1
            c, d = a + nx, a + nx + 1
            for t in ((a, b, d), (a, d, c)):
                coef = (rest[t[2]] - rest[t[0]]) / (rest[t[1]] - rest[t[0]])
                row = np.zeros(n_v, complex)
                row[t[0]] += -1 + coef
                row[t[1]] += -coef
                row[t[2]] += 1
                rows.append(row)
    A = np.vstack([np.sqrt(wp) * B.astype(complex), np.sqrt(ws) * np.array(rows)])
    return np.linalg.pinv(A)[:, : len(sample_xy)] * np.sqrt(wp)


def make_image(name: str, camera: Camera, synth_every: int = 7) -> PackageImage:
    """One input photo of the scene with labels, samples and operators."""
    col, z, fg, hit = trace(camera)
    H, W = z.shape
    photo = np.round(col * 255).astype(np.uint8)
    ys, xs = np.mgrid[0:H, 0:W]
    block = (ys // BLOCK) * ((W + BLOCK - 1) // BLOCK) + xs // BLOCK
    _, labels = np.unique(block * 2 + fg, return_inverse=True)
    labels = labels.reshape(H, W).astype(np.int32)
    S = int(labels.max()) + 1
    lattice = (xs % 3 == 1) & (ys % 3 == 1) & hit
    sxy = np.column_stack([xs[lattice], ys[lattice]]).astype(np.float32)
    sdepth = z[lattice].astype(np.float32)
    ssp = labels[lattice].astype(np.int32)
    synth_sp = np.arange(S) % synth_every == 3
    source = np.where(synth_sp[ssp], SOURCE_SYNTH, SOURCE_MVS).astype(np.uint8)
    flags = np.where(synth_sp, SP_TARGET | SP_FILLED, 0).astype(np.uint8)
    med = np.zeros(S, np.float32)
    centroid = np.zeros((S, 2), np.float32)
    origins = np.zeros((S, 2), np.float32)
    shapes = np.zeros((S, 2), np.int32)
    v_off, s_off, o_off = [0], [0], [0]
    s_index: list[NDArray[np.int32]] = []
    blocks: list[NDArray[np.complex64]] = []
    for s in range(S):
        m = labels == s
        centroid[s] = [xs[m].mean(), ys[m].mean()]
        idx = np.flatnonzero(ssp == s)
        if len(idx) == 0:
            v_off.append(v_off[-1])
            s_off.append(s_off[-1])
            o_off.append(o_off[-1])
            continue
        med[s] = np.median(sdepth[idx])
        x0, y0 = xs[m].min() - 1.0, ys[m].min() - 1.0
        nx = int(np.ceil((xs[m].max() + 1.0 - x0) / CELL)) + 1
        ny = int(np.ceil((ys[m].max() + 1.0 - y0) / CELL)) + 1
        origins[s] = [x0, y0]
        shapes[s] = [nx, ny]
        Wop = grid_operator(np.array([x0, y0]), nx, ny, CELL, sxy[idx].astype(float))
        s_index.append(idx.astype(np.int32))
        blocks.append(Wop.astype(np.complex64).ravel())
        v_off.append(v_off[-1] + nx * ny)
        s_off.append(s_off[-1] + len(idx))
        o_off.append(o_off[-1] + Wop.size)
    return PackageImage(
        name=name,
        camera=camera,
        photo=photo,
        labels=labels,
        sample_xy=sxy,
        sample_depth=sdepth,
        sample_source=source,
        sample_sp=ssp,
        sp_flags=flags,
        sp_median_depth=med,
        sp_centroid=centroid,
        sp_has_correspondence=~synth_sp,
        grid_origin=origins,
        grid_shape=shapes,
        cell_size=CELL,
        vertex_offset=np.array(v_off, np.int64),
        sample_offset=np.array(s_off, np.int64),
        sample_index=np.concatenate(s_index) if s_index else np.zeros(0, np.int32),
        operator_offset=np.array(o_off, np.int64),
        operators=np.concatenate(blocks) if blocks else np.zeros(0, np.complex64),
        condition_numbers=np.ones(S, np.float32),
    )


def input_camera(x: float, width: int = 160, height: int = 120) -> Camera:
    """An input camera at (x, 0, 0) looking along +z."""
    c = np.array([x, 0.0, 0.0])
    return Camera(K=intrinsics(width, height), R=np.eye(3), t=-c, width=width, height=height)


def novel_camera(
    position: tuple[float, float, float],
    target: tuple[float, float, float] = (0.0, 0.0, 6.0),
    width: int = 160,
    height: int = 120,
) -> Camera:
    """A novel camera at `position` looking at `target` (image up = world −y)."""
    R = look_at(np.array(position, float), np.array(target, float))
    return Camera(
        K=intrinsics(width, height), R=R, t=-R @ np.array(position, float), width=width, height=height
    )


def make_package(
    xs: tuple[float, ...] = (-0.6, -0.3, 0.0, 0.3, 0.6), width: int = 160, height: int = 120
) -> Package:
    """The packaged scene seen by input cameras at x in `xs`."""
    images = [make_image(f"img{i:02d}.png", input_camera(x, width, height)) for i, x in enumerate(xs)]
    return Package(
        root="<synthetic>",
        manifest={"format_version": 1, "synthetic": True},
        images=images,
        correspondences=np.zeros((0, 4), np.int32),
        points=np.zeros((0, 3), np.float32),
    )
