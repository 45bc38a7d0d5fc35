"""Pass 0: which input cameras to warp for a novel view.

The k input cameras nearest the novel camera by centre position, with the angle between viewing
directions as a penalty:

    penalty_i = ‖c_i − c‖ + orientation_weight · scene_depth · angle(forward_i, forward)

`scene_depth` (median superpixel depth of the package) turns the angle (radians) into a length: with
the default weight 0.5, turning by 1 rad costs as much as moving half the distance to the scene.
Ties are broken by image index so the choice is deterministic.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from proto.package import Package


def package_scene_depth(package: Package) -> float:
    """Median of the positive superpixel median depths over all images (1.0 when there are none)."""
    depths = [d[d > 0] for d in (np.asarray(im.sp_median_depth, np.float64) for im in package.images)]
    alld = np.concatenate(depths) if depths else np.zeros(0)
    alld = alld[np.isfinite(alld)]
    return float(np.median(alld)) if len(alld) else 1.0


def selection_penalties(
    centers: NDArray[np.float64],
    forwards: NDArray[np.float64],
    camera: Camera,
    orientation_weight: float,
    scene_depth: float,
) -> NDArray[np.float64]:
    """(N,) penalties of the input cameras (centres and unit viewing directions, (N,3) each)."""
    dist = np.linalg.norm(centers - camera.center[None, :], axis=1)
    cosang = np.clip(forwards @ camera.forward, -1.0, 1.0)
    return dist + orientation_weight * scene_depth * np.arccos(cosang)


class CameraSelector:
    """Selects input cameras of one package (centres/directions computed once)."""

    def __init__(self, package: Package, orientation_weight: float = 0.5) -> None:
        self.orientation_weight = float(orientation_weight)
        self.scene_depth = package_scene_depth(package)
        cams = [im.camera for im in package.images]
        self.centers = np.array([c.center for c in cams], np.float64).reshape(-1, 3)
        self.forwards = np.array([c.forward for c in cams], np.float64).reshape(-1, 3)

    def penalties(self, camera: Camera) -> NDArray[np.float64]:
        """(N,) selection penalty of every input camera for `camera`."""
        return selection_penalties(
            self.centers, self.forwards, camera, self.orientation_weight, self.scene_depth
        )

    def select(self, camera: Camera, exclude: frozenset[int] = frozenset(), k: int = 4) -> list[int]:
        """Indices of the `k` lowest-penalty input images not in `exclude`, best first."""
        pen = self.penalties(camera)
        idx = np.array([i for i in range(len(pen)) if i not in exclude and np.isfinite(pen[i])], int)
        if len(idx) == 0 or k <= 0:
            return []
        order = np.lexsort((idx, pen[idx]))
        return [int(i) for i in idx[order[:k]]]
