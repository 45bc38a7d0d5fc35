"""A tiny analytic scene for render-mode tests: a textured façade plane, optionally with a box in
front of it, photographed by a row of cameras; photos and novel-view ground truth are exact.

World: the façade is the plane z = FACADE_Z (metres) facing −z; cameras at y = 0, z = 0 look along
+z (R = I); the texture is a smooth colour function of (x, y) on the plane. `make_package` returns a
`proto.package.Package` with photos, depth samples on a grid, one superpixel per 8×8 block and the
proxy mesh extras, with empty warp operators (enough for the baselines; "ours" needs real operators).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from proto.package import SOURCE_MVS, Package, PackageImage

FACADE_Z = 5.0


def texture(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """(…, 3) RGB in [0, 1] of the façade at world (x, y)."""
    r = 0.5 + 0.4 * np.sin(2.1 * x) * np.cos(1.7 * y)
    g = 0.5 + 0.4 * np.sin(1.3 * x + 0.5 * y + 1.0)
    b = 0.5 + 0.4 * np.cos(2.7 * y - 0.6 * x)
    return np.stack([r, g, b], -1)


def camera_at(x: float, width: int = 64, height: int = 48, f: float = 50.0, yaw: float = 0.0) -> Camera:
    """A camera at (x, 0, 0) looking along +z, turned by `yaw` radians about the vertical axis."""
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    return Camera(K=K, R=R, t=-R @ np.array([x, 0.0, 0.0]), width=width, height=height)


def render_truth(cam: Camera) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """Exact photo (H, W, 3) uint8 of the façade and its z-depth map (H, W)."""
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
    uv = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    rays = cam.pixel_rays(uv)
    s = (FACADE_Z - cam.center[2]) / rays[:, 2]
    X = cam.center[None, :] + rays * s[:, None]
    col = texture(X[:, 0], X[:, 1])
    depth = cam.world_to_camera(X)[:, 2]
    img = (np.clip(col, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(cam.height, cam.width, 3)
    return img, depth.reshape(cam.height, cam.width)


def package_image(name: str, cam: Camera, step: int = 2) -> PackageImage:
    """One PackageImage of the façade with depth samples every `step` pixels."""
    photo, depth = render_truth(cam)
    h, w = depth.shape
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float32)
    z = depth[ys.ravel(), xs.ravel()].astype(np.float32)
    labels = ((np.arange(h)[:, None] // 8) * ((w + 7) // 8) + np.arange(w)[None, :] // 8).astype(np.int32)
    n_sp = int(labels.max()) + 1
    sample_sp = labels[ys.ravel(), xs.ravel()]
    sp_depth = np.zeros(n_sp, np.float32)
    for s in range(n_sp):
        sp_depth[s] = np.median(z[sample_sp == s])
    cy, cx = np.mgrid[0:h, 0:w]
    centroid = np.stack(
        [
            np.bincount(labels.ravel(), cx.ravel()) / np.bincount(labels.ravel()),
            np.bincount(labels.ravel(), cy.ravel()) / np.bincount(labels.ravel()),
        ],
        1,
    )
    zeros_off = np.zeros(n_sp + 1, np.int64)
    return PackageImage(
        name=name,
        camera=cam,
        photo=photo,
        labels=labels,
        sample_xy=xy,
        sample_depth=z,
        sample_source=np.full(len(z), SOURCE_MVS, np.uint8),
        sample_sp=sample_sp.astype(np.int32),
        sp_flags=np.zeros(n_sp, np.uint8),
        sp_median_depth=sp_depth,
        sp_centroid=centroid.astype(np.float32),
        sp_has_correspondence=np.ones(n_sp, bool),
        grid_origin=np.zeros((n_sp, 2), np.float32),
        grid_shape=np.zeros((n_sp, 2), np.int32),
        cell_size=8.0,
        vertex_offset=zeros_off,
        sample_offset=zeros_off.copy(),
        sample_index=np.zeros(0, np.int32),
        operator_offset=zeros_off.copy(),
        operators=np.zeros(0, np.complex64),
        condition_numbers=np.zeros(n_sp, np.float32),
    )


def facade_proxy(
    half_width: float = 6.0, half_height: float = 4.0, n: int = 12
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """A regular triangle grid (vertices (V, 3), faces (F, 3)) on the façade plane."""
    gx, gy = np.meshgrid(
        np.linspace(-half_width, half_width, n + 1), np.linspace(-half_height, half_height, n + 1)
    )
    V = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, FACADE_Z)]).astype(np.float32)
    faces = []
    for r in range(n):
        for c in range(n):
            a = r * (n + 1) + c
            faces += [[a, a + 1, a + n + 1], [a + 1, a + n + 2, a + n + 1]]
    return V, np.array(faces, np.int32)


def make_package(
    xs: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0),
    with_proxy: bool = True,
    width: int = 64,
    height: int = 48,
) -> Package:
    """The façade photographed from cameras at x in `xs` (metres)."""
    images = [package_image(f"{i:04d}.png", camera_at(x, width, height)) for i, x in enumerate(xs)]
    pts = np.concatenate([im.camera.backproject(im.sample_xy, im.sample_depth) for im in images]).astype(
        np.float32
    )
    extras = {}
    if with_proxy:
        V, F = facade_proxy()
        extras = {"proxy_vertices": V, "proxy_faces": F}
    return Package(
        root="",
        manifest={"format_version": 1, "images": []},
        images=images,
        correspondences=np.zeros((0, 4), np.int32),
        points=pts,
        extras=extras,
    )
