"""proxy_mesh: a Poisson surface of the reconstructed points — the geometric proxy of the `ulr` baseline.

Input: every image's reconstructed depth samples (SfM + MVS, from `depth_samples`) back-projected to
world points; each point remembers the camera it was seen from. Normals: PCA over the `knn` nearest
neighbours (scipy cKDTree), the smallest principal direction, flipped to face the point's camera.
Surface: screened Poisson reconstruction through `pycolmap.poisson_meshing` (COLMAP's PoissonRecon
with density trimming), read back from its PLY. Faces farther than `max_face_distance` × the median
point spacing from every input point are dropped (Poisson closes the surface far from the data).

If Poisson cannot run (pycolmap missing or failing, fewer than `min_points` points) the stage falls
back to fused per-image depth meshes: each image's samples triangulated in image space (Delaunay),
triangles across depth discontinuities dropped — the same construction as the `videomesh` baseline's
meshes, concatenated. The result says which method produced it.

Output: `ProxyMesh` (vertices (V, 3) float32 world points, faces (F, 3) int32, the method used); the
package writer (worker.package_arrays) stores them as the extras "proxy_vertices" / "proxy_faces".
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
from numpy.typing import NDArray
from scipy.spatial import Delaunay, QhullError, cKDTree

from worker.artifacts import Calibration, DepthSamples
from worker.pipeline import Stage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    max_points: int = 120_000
    """Points given to Poisson (uniformly subsampled above this)."""
    knn: int = 16
    """Neighbours of the PCA normal estimate."""
    depth: int = 8
    """Poisson octree depth (resolution ≈ scene extent / 2^depth); time and faces grow ~3–4× per level
    (100k points, 1 thread, loaded 2-core machine: depth 8 5.1 s, depth 9 16.9 s)."""
    trim: float = 7.0
    """COLMAP's density trim: higher removes more low-density (extrapolated) surface."""
    point_weight: float = 1.0
    """Screening weight of the points (0 = unscreened Poisson)."""
    max_face_distance: float = 30.0
    """Faces whose centroid is farther than this × the median point spacing from all points are dropped
    (fountain-P11: 6 left the ground uncovered, proxy coverage of the views 0.53–0.79; 30 gives 0.68–0.94,
    about what no filter gives: COLMAP's trim already removes most extrapolated surface)."""
    min_points: int = 100
    """Below this many points Poisson is not attempted (fallback)."""
    fallback_relative_depth_step: float = 0.1
    """Fallback meshes: a triangle whose (z_max − z_min)/z_min exceeds this is dropped."""
    fallback_max_samples: int = 20_000
    """Fallback meshes: samples triangulated per image."""
    threads: int = 1
    """Poisson (OpenMP) threads. On the shared 2-core machines 2 threads were 7× slower than 1 (depth 7,
    100k points: 17.9 s vs 2.5 s) — the threads spin while the other core is busy."""


@dataclass
class ProxyMesh:
    """The stage's output; worker.package_arrays stores `vertices`/`faces` as the package extras
    "proxy_vertices" / "proxy_faces"."""

    vertices: NDArray[np.float32]
    """(V, 3) world points."""
    faces: NDArray[np.int32]
    """(F, 3) vertex indices."""
    method: str
    """"poisson" | "depth_meshes" (fallback) | "empty"."""
    n_points: int
    """Input points used."""


def gather_points(
    calib: Calibration, samples: DepthSamples, max_points: int, seed: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World points (N, 3) of all reconstructed samples and, per point, its camera centre (N, 3)."""
    pts, eyes = [], []
    for cam, s in zip(calib.cameras, samples.images, strict=False):
        if cam is None or len(s.depth) == 0:
            continue
        d = np.asarray(s.depth, np.float64)
        ok = np.isfinite(d) & (d > 0) & np.isfinite(s.xy).all(1)
        X = cam.backproject(np.asarray(s.xy, np.float64)[ok], d[ok])
        pts.append(X)
        eyes.append(np.repeat(cam.center[None, :], len(X), axis=0))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    P, E = np.concatenate(pts), np.concatenate(eyes)
    if len(P) > max_points:
        pick = np.sort(np.random.default_rng(seed).choice(len(P), max_points, replace=False))
        P, E = P[pick], E[pick]
    return P, E


def estimate_normals(points: NDArray[np.float64], eyes: NDArray[np.float64], knn: int) -> NDArray[np.float64]:
    """Unit normals (N, 3): PCA of the `knn` nearest neighbours, oriented towards each point's camera."""
    n = len(points)
    if n == 0:
        return np.zeros((0, 3))
    k = int(min(max(knn, 3), n))
    _, idx = cKDTree(points).query(points, k=k)
    idx = np.asarray(idx).reshape(n, k)
    nb = points[idx]  # (N, k, 3)
    centred = nb - nb.mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    normals = vecs[:, :, 0]
    to_eye = eyes - points
    flip = np.einsum("ij,ij->i", normals, to_eye) < 0
    normals[flip] *= -1
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    bad = ~np.isfinite(norm[:, 0]) | (norm[:, 0] < 1e-12)
    fallback = to_eye / np.maximum(np.linalg.norm(to_eye, axis=1, keepdims=True), 1e-12)
    normals = np.where(bad[:, None], fallback, normals / np.maximum(norm, 1e-12))
    return normals


def write_ply(path: Path, points: NDArray[np.float64], normals: NDArray[np.float64]) -> None:
    """Binary little-endian PLY with x y z nx ny nz red green blue (colours grey), as COLMAP reads it."""
    n = len(points)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    dt = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    rec = np.empty(n, dt)
    rec["p"], rec["n"], rec["c"] = points, normals, 128
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


_PLY_TYPES = {
    "char": "i1",
    "uchar": "u1",
    "short": "<i2",
    "ushort": "<u2",
    "int": "<i4",
    "uint": "<u4",
    "float": "<f4",
    "double": "<f8",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "float32": "<f4",
    "float64": "<f8",
}


def read_ply_mesh(path: Path) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Vertices (V, 3) and triangles (F, 3) of a binary little-endian PLY (as COLMAP writes it)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for line in header:
        parts = line.split()
        if parts and parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts and parts[0] == "property" and elements:
            elements[-1][2].append(tuple(parts[1:]))
    offset = end + len(b"end_header\n")
    verts = np.zeros((0, 3), np.float32)
    faces = np.zeros((0, 3), np.int32)
    for name, count, props in elements:
        if name == "vertex":
            dt = np.dtype([(p[-1], _PLY_TYPES[p[0]]) for p in props])
            rec = np.frombuffer(data, dt, count, offset)
            verts = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float32)
            offset += dt.itemsize * count
        elif name == "face":
            if len(props) != 1 or props[0][0] != "list":
                raise ValueError(f"{path}: unsupported face layout {props}")
            ct, it = _PLY_TYPES[props[0][1]], _PLY_TYPES[props[0][2]]
            dt = np.dtype([("n", ct), ("v", it, 3)])
            rec = np.frombuffer(data, dt, count, offset)
            if count and not (rec["n"] == 3).all():
                raise ValueError(f"{path}: only triangle meshes are supported")
            faces = rec["v"].astype(np.int32)
            offset += dt.itemsize * count
        else:
            raise ValueError(f"{path}: unexpected element {name!r} before the mesh")
    return verts, faces


def poisson_mesh(
    points: NDArray[np.float64], normals: NDArray[np.float64], config: Config
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Screened Poisson surface of oriented points via pycolmap; raises RuntimeError when it fails."""
    with tempfile.TemporaryDirectory(prefix="ibr-poisson-") as tmp:
        src, dst = Path(tmp) / "points.ply", Path(tmp) / "mesh.ply"
        write_ply(src, points, normals)
        opts = pycolmap.PoissonMeshingOptions()
        opts.depth = int(config.depth)
        opts.trim = float(config.trim)
        opts.point_weight = float(config.point_weight)
        opts.color = False
        opts.num_threads = int(config.threads)
        pycolmap.poisson_meshing(str(src), str(dst), opts)
        if not dst.exists():
            raise RuntimeError("pycolmap.poisson_meshing wrote no mesh")
        return read_ply_mesh(dst)


def drop_far_faces(
    verts: NDArray[np.float32], faces: NDArray[np.int32], points: NDArray[np.float64], factor: float
) -> NDArray[np.int32]:
    """Faces whose centroid lies within factor × median point spacing of some input point."""
    if not len(faces) or not len(points):
        return faces
    tree = cKDTree(points)
    spacing, _ = tree.query(points[: min(len(points), 20000)], k=2)
    h = float(np.median(spacing[:, 1])) if spacing.ndim == 2 else 0.0
    if not np.isfinite(h) or h <= 0:
        return faces
    cent = verts[faces].astype(np.float64).mean(1)
    d, _ = tree.query(cent, k=1)
    return faces[d <= factor * h]


def depth_meshes(
    calib: Calibration, samples: DepthSamples, config: Config
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Fallback proxy: every image's samples triangulated in image space, discontinuities dropped."""
    verts, faces, base = [], [], 0
    rng = np.random.default_rng(0)
    for cam, s in zip(calib.cameras, samples.images, strict=False):
        if cam is None or len(s.depth) < 3:
            continue
        xy = np.asarray(s.xy, np.float64)
        z = np.asarray(s.depth, np.float64)
        ok = np.isfinite(z) & (z > 0) & np.isfinite(xy).all(1)
        xy, z = xy[ok], z[ok]
        if len(z) > config.fallback_max_samples:
            pick = rng.choice(len(z), config.fallback_max_samples, replace=False)
            xy, z = xy[pick], z[pick]
        _, uniq = np.unique(np.round(xy, 3), axis=0, return_index=True)
        xy, z = xy[uniq], z[uniq]
        if len(z) < 3:
            continue
        try:
            tri = Delaunay(xy).simplices
        except (QhullError, ValueError):
            continue
        zt = z[tri]
        keep = (zt.max(1) - zt.min(1)) / np.maximum(zt.min(1), 1e-12) <= config.fallback_relative_depth_step
        verts.append(cam.backproject(xy, z).astype(np.float32))
        faces.append(tri[keep].astype(np.int32) + base)
        base += len(xy)
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    return np.concatenate(verts), np.concatenate(faces)


def compact(
    verts: NDArray[np.float32], faces: NDArray[np.int32]
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Drop vertices no face uses (renumbering the faces)."""
    if not len(faces):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    used, inverse = np.unique(faces.ravel(), return_inverse=True)
    return verts[used], inverse.reshape(-1, 3).astype(np.int32)


def run(config: Config, calibrate: Calibration, depth_samples: DepthSamples) -> ProxyMesh:
    """The stage: Poisson proxy (or the documented fallback) of the reconstructed points."""
    points, eyes = gather_points(calibrate, depth_samples, config.max_points)
    method = "poisson"
    verts, faces = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    if len(points) >= config.min_points:
        try:
            normals = estimate_normals(points, eyes, config.knn)
            verts, faces = poisson_mesh(points, normals, config)
            faces = drop_far_faces(verts, faces, points, config.max_face_distance)
        except (ImportError, RuntimeError, ValueError, OSError) as e:
            log.warning("proxy_mesh: Poisson reconstruction failed (%s); using fused depth meshes", e)
            faces = np.zeros((0, 3), np.int32)
    if not len(faces):
        method = "depth_meshes"
        verts, faces = depth_meshes(calibrate, depth_samples, config)
        if not len(faces):
            method = "empty"
    verts, faces = compact(verts, faces)
    log.info("proxy_mesh: %s, %d points → %d vertices, %d faces", method, len(points), len(verts), len(faces))
    return ProxyMesh(
        vertices=np.ascontiguousarray(verts, np.float32),
        faces=np.ascontiguousarray(faces, np.int32),
        method=method,
        n_points=int(len(points)),
    )


def stage(config: Config) -> Stage:
    return Stage(name="proxy_mesh", config=config, deps=("calibrate", "depth_samples"), run=run, version="2")
