"""The render engine interface: one `Renderer` per loaded package, several backends and modes.

Usage::

    renderer = create_renderer(package, backend="gl")        # or "reference" (numpy/OpenCV)
    frame = renderer.render(RenderRequest(camera=novel_camera, mode="ours"))
    frame.rgb        # (H, W, 3) uint8, always finite, H/W = camera.height/width
    frame.stats      # timings_ms, hole_fraction, holes_ran, cameras_used, mode, backend, ...

Errors: `render()` raises `proto.cameras.InvalidPoseError` for an unusable camera (non-finite K/R/t,
R not a rotation, non-positive focal length, size ≤ 0 or > `MAX_SIZE` per side) and nothing else:
any other failure inside a mode is logged and turned into a black frame with ``stats["error"]``.

Modes and the registry
----------------------
A *mode* is a function ``fn(state: RendererState, request: RenderRequest) -> Frame`` registered per
backend with `register_mode(name, backend, fn)` (``backend="*"`` registers one function for every
backend). `MODES[name][backend]` holds them. "ours" and "ours-nosynth" (the same renderer with every
superpixel whose depth was synthesized left out) are registered by `server.render.reference` and
`server.render.gl`; the baselines ("ulr", "videomesh", "nearest") by `server.render.baselines`, which
`create_renderer` imports if present. A mode function:

- gets a `RendererState`: the package, the `RenderConfig`, `state.select_cameras(camera, exclude, k)`
  (the shared camera selection, `server.render.camera_selection`), `state.cache` (a dict a mode may
  use for its own per-package resources: proxy meshes, GL buffers; key by mode name) and, for the GL
  backend, `state.gl` (`server.render.gl.resources.GLResources`: the shared context, the per-image
  textures ``gl.image_textures(i)`` and the reusable passes);
- runs, for the "gl" backend, with the process-wide GL lock held and the shared context current
  (`server.render.gl.context`), so it may issue GL calls directly;
- may reuse the blend utilities: `server.render.reference.blend` (numpy: penalties, best-2 weights)
  and `server.render.poisson` (hole filling, numpy), and on GL `state.gl.blend_pass` /
  `state.gl.poisson_pass`;
- returns a `Frame`; the engine validates the camera before, and after the call fills missing stats
  (mode, backend, timings_ms.total), replaces a wrong-shaped or missing image by black and never lets
  a non-InvalidPoseError exception out.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera, InvalidPoseError
from proto.package import Package

log = logging.getLogger(__name__)

MAX_SIZE = 8192
"""Largest accepted output width or height, pixels."""

BACKENDS = ("gl", "reference")


@dataclass
class RenderRequest:
    """One frame to render."""

    camera: Camera
    """The novel view (proto.cameras conventions); its width/height are the output size."""
    mode: str = "ours"
    """"ours" | "ours-nosynth" | "ulr" | "videomesh" | "nearest" (see `MODES`)."""
    exclude: frozenset[int] = frozenset()
    """Input image indices the renderer may not use (leave-one-out evaluation)."""


@dataclass
class Frame:
    """A rendered frame."""

    rgb: NDArray[np.uint8]
    """(H, W, 3) RGB, always finite."""
    stats: dict[str, Any] = field(default_factory=dict)
    """timings_ms {select, warp, blend, holes, total, ...} (milliseconds), hole_fraction (of the output
    pixels no input covered, before hole filling), holes_ran (bool), cameras_used (list of input image
    indices), mode, backend, n_triangles (drawn), and "error" (message) when the frame is a fallback."""


class Renderer(Protocol):
    """Renders novel views of one package."""

    def render(self, request: RenderRequest) -> Frame: ...

    def close(self) -> None:
        """Release this renderer's resources (GPU textures and buffers)."""
        ...


@dataclass
class RenderConfig:
    """Parameters of the renderer (defaults measured on fountain-P11; see docs/renderer.md)."""

    n_cameras: int = 4
    """Input cameras warped per frame (pass 1)."""
    orientation_weight: float = 0.5
    """Camera selection: penalty = ‖c_i − c‖ + orientation_weight · scene_depth · angle(forward_i,
    forward) (angle in radians, scene_depth = median superpixel depth over the package): an angle of
    1 rad costs as much as moving half the scene distance."""
    near_fraction: float = 1e-2
    """A superpixel is dropped when a sample lies closer than near_fraction · scene_depth to the novel
    camera plane (or behind it)."""
    max_vertex_coord: float = 1e5
    """Warped vertices farther than this from the origin (pixels) drop their superpixel (grazing)."""
    max_stretch: float = 2.0
    """A superpixel whose warped grid covers more than this times its rest area at the novel view's
    scale of its median depth is dropped (sheared warps of superpixels with outlier / straddling
    sample depths; server.render.reference.warp). inf disables the guard."""
    matte_radius: int = 2
    """Soft matte: a superpixel also covers source pixels within this many pixels of its label region
    whose own superpixel has a median depth within `matte_depth_tolerance` (fills cracks)."""
    matte_depth_tolerance: float = 0.05
    """Relative median-depth difference under which a neighbour counts as "close"."""
    matte_depth_push: float = 0.05
    """Matte-extension fragments are depth-tested as if `1 + push` times farther, so real pixels of
    the neighbour win where both exist and the extension only fills cracks (0.02 → 0.05: +0.0007–0.0011
    leave-one-out SSIM on the three real scenes, PSNR not lower; docs/benchmarks.md "The bars")."""
    blend_epsilon: float = 1e-3
    """Blend weights (ULR style, best 2 of the candidates): w_i = (1 − p_i/p_3) / (p_i + ε) with p the
    angular penalty in radians and p_3 the third-best penalty (∞ if fewer than 3 cover the pixel)."""
    unreliable_factor: float = 1.5
    """One of the two synthesized without correspondence, the other not: the other's weight × this."""
    farther_factor: float = 1.5
    """Both synthesized: the farther one's weight × this."""
    gl_pass_timings: bool = True
    """GL: wait for the GPU after the warp and hole passes so that timings_ms are per pass (the blend
    is always waited for: its samples query gives the hole fraction). False lets the CPU submit ahead
    (measured in docs/renderer.md)."""
    poisson_levels: int = 8
    """Multigrid levels of the hole filling (coarsest level at most a few pixels)."""
    poisson_iterations: int = 2
    """Jacobi sweeps per level (the coarsest gets `poisson_coarse_iterations`)."""
    poisson_coarse_iterations: int = 16
    """Jacobi sweeps on the coarsest level."""


ModeFn = Callable[["RendererState", RenderRequest], Frame]

MODES: dict[str, dict[str, ModeFn]] = {}
"""Registry: mode name → {backend name or "*": function}."""


def register_mode(name: str, backend: str, fn: ModeFn) -> None:
    """Register `fn` as mode `name` for `backend` ("gl", "reference" or "*" for both)."""
    if backend not in (*BACKENDS, "*"):
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS} or '*'")
    MODES.setdefault(name, {})[backend] = fn


def mode_function(name: str, backend: str) -> ModeFn | None:
    """The function registered for `name` on `backend` (or for every backend), or None."""
    entry = MODES.get(name, {})
    return entry.get(backend) or entry.get("*")


def validate_camera(camera: Camera) -> None:
    """Raise InvalidPoseError with a clear message unless `camera` can be rendered."""
    if not isinstance(camera, Camera):
        raise InvalidPoseError(f"expected a proto.cameras.Camera, got {type(camera).__name__}")
    try:
        w, h = int(camera.width), int(camera.height)
    except (TypeError, ValueError, OverflowError) as e:
        raise InvalidPoseError(f"camera size must be integers, got {camera.width!r}×{camera.height!r}") from e
    if not (0 < w <= MAX_SIZE and 0 < h <= MAX_SIZE):
        raise InvalidPoseError(f"output size must be within 1..{MAX_SIZE} per side, got {w}×{h}")
    camera.validate()
    K = camera.K
    if abs(K[1, 0]) > 0 or abs(K[2, 0]) > 0 or abs(K[2, 1]) > 0:
        raise InvalidPoseError("camera K must be upper triangular with K[2] = (0, 0, 1)")
    if not (K[0, 0] < 1e7 and K[1, 1] < 1e7):
        raise InvalidPoseError(f"camera focal lengths must be below 1e7 px, got {K[0, 0]}, {K[1, 1]}")


class RendererState:
    """Everything a mode function may use; one per `create_renderer` call (one package, one backend)."""

    def __init__(self, package: Package, backend: str, config: RenderConfig) -> None:
        from server.render.camera_selection import CameraSelector

        self.package = package
        self.backend = backend
        self.config = config
        self.selector = CameraSelector(package, orientation_weight=config.orientation_weight)
        self.scene_depth: float = self.selector.scene_depth
        """Median superpixel depth over the package (scene units): the scale of relative thresholds."""
        self.cache: dict[str, Any] = {}
        """Per-package resources of modes, keyed by mode name (lazily filled by the modes)."""
        self.gl: Any = None
        """GL backend: `server.render.gl.resources.GLResources` (set by create_renderer)."""

    def select_cameras(
        self, camera: Camera, exclude: frozenset[int] = frozenset(), k: int | None = None
    ) -> list[int]:
        """The `k` (default config.n_cameras) input images nearest `camera`, best first."""
        return self.selector.select(camera, exclude, self.config.n_cameras if k is None else k)


def black_frame(camera: Camera, mode: str, backend: str, error: str | None = None) -> Frame:
    """A black frame of the camera's size with the standard stats (error set when given)."""
    rgb = np.zeros((int(camera.height), int(camera.width), 3), np.uint8)
    stats: dict[str, Any] = {
        "timings_ms": {},
        "hole_fraction": 1.0,
        "holes_ran": False,
        "cameras_used": [],
        "mode": mode,
        "backend": backend,
        "n_triangles": 0,
    }
    if error is not None:
        stats["error"] = error
    return Frame(rgb=rgb, stats=stats)


class EngineRenderer:
    """The `Renderer` returned by `create_renderer`: validates, dispatches to the mode, never crashes."""

    def __init__(self, state: RendererState) -> None:
        self.state = state

    @property
    def backend(self) -> str:
        return self.state.backend

    def close(self) -> None:
        """Release the GPU resources of this renderer (the shared context stays)."""
        if self.state.gl is not None:
            self.state.gl.release()

    def render(self, request: RenderRequest) -> Frame:
        """Render `request`; raises InvalidPoseError only (see the module docstring)."""
        validate_camera(request.camera)
        t0 = time.perf_counter()
        backend = self.state.backend
        fn = mode_function(request.mode, backend)
        if fn is None:
            known = sorted(m for m in MODES if mode_function(m, backend) is not None)
            return black_frame(
                request.camera,
                request.mode,
                backend,
                f"unknown mode {request.mode!r} for backend {backend!r}; known: {known}",
            )
        try:
            if backend == "gl":
                from server.render.gl.context import gl_lock

                with gl_lock():
                    frame = fn(self.state, request)
            else:
                frame = fn(self.state, request)
        except InvalidPoseError:
            raise
        except Exception as e:  # a bug or a degenerate package must not kill the session
            log.exception("render failed (mode %s, backend %s)", request.mode, backend)
            frame = black_frame(request.camera, request.mode, backend, f"{type(e).__name__}: {e}")
        return _sanitise(frame, request, backend, t0)


def _sanitise(frame: Frame, request: RenderRequest, backend: str, t0: float) -> Frame:
    h, w = int(request.camera.height), int(request.camera.width)
    rgb = getattr(frame, "rgb", None)
    stats = dict(getattr(frame, "stats", None) or {})
    if not isinstance(rgb, np.ndarray) or rgb.shape != (h, w, 3):
        stats.setdefault("error", f"mode returned an image of shape {getattr(rgb, 'shape', None)}")
        rgb = np.zeros((h, w, 3), np.uint8)
    elif rgb.dtype != np.uint8:
        rgb = np.clip(np.nan_to_num(rgb.astype(np.float64), nan=0.0), 0, 255).astype(np.uint8)
    stats.setdefault("mode", request.mode)
    stats.setdefault("backend", backend)
    stats.setdefault("hole_fraction", 0.0)
    stats.setdefault("holes_ran", False)
    stats.setdefault("cameras_used", [])
    stats.setdefault("n_triangles", 0)
    timings = dict(stats.get("timings_ms") or {})
    timings["total"] = (time.perf_counter() - t0) * 1e3
    stats["timings_ms"] = timings
    return Frame(rgb=np.ascontiguousarray(rgb), stats=stats)


_import_lock = threading.Lock()


def _load_modes(backend: str) -> None:
    """Import the modules that register modes for `backend` (ours + baselines when present)."""
    with _import_lock:
        importlib.import_module("server.render.reference")
        if backend == "gl":
            importlib.import_module("server.render.gl")
        try:
            importlib.import_module("server.render.baselines")
        except ModuleNotFoundError as e:
            if e.name not in ("server.render.baselines",):
                raise
            log.debug("no baselines package: only the 'ours' modes are available")


def available_modes(backend: str = "gl") -> list[str]:
    """Names of the modes `backend` can render (imports the mode modules first)."""
    _load_modes(backend)
    return sorted(m for m in MODES if mode_function(m, backend) is not None)


def create_renderer(package: Package, backend: str = "gl", config: RenderConfig | None = None) -> Renderer:
    """A renderer for `package` on `backend` ("gl": moderngl on the shared EGL context; "reference":
    numpy/OpenCV). The static warp data of every image is built and, for "gl", uploaded here (once per
    renderer: ~0.1 s per 768×512 image), so that frame times do not depend on which cameras were seen."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    _load_modes(backend)
    state = RendererState(package, backend, config or RenderConfig())
    from server.render.reference import image_geometry

    for i in range(len(package.images)):  # static warp data now, so frame times stay flat
        image_geometry(state, i)
    if backend == "gl":
        from server.render.gl.resources import GLResources

        state.gl = GLResources(state)
        state.gl.upload_all()
    renderer = EngineRenderer(state)
    if backend == "gl" and package.images:
        _warm_up(renderer, package)
    return renderer


def _warm_up(renderer: EngineRenderer, package: Package) -> None:
    """Two tiny frames so that the driver compiles every shader variant now, not in the first frame."""
    cam = package.images[0].camera.scaled(64, 48)
    back = renderer.state.scene_depth * 0.5  # stepped back: the photo's borders show → hole filling
    cam_back = Camera(K=cam.K, R=cam.R, t=cam.t + np.array([0.0, 0.0, back]), width=64, height=48)
    for c in (cam, cam_back):
        frame = renderer.render(RenderRequest(camera=c, mode="ours"))
        if "error" in frame.stats:
            log.warning("GL warm-up frame failed: %s", frame.stats["error"])
