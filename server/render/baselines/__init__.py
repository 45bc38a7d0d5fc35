"""Baseline render modes for side-by-side comparison with "ours" (registered in the engine's registry).

- `ulr`: unstructured lumigraph on the package's Poisson proxy mesh (server.render.baselines.ulr);
- `videomesh`: direct 3D reprojection of each image's triangulated depth samples (…videomesh);
- `nearest`: nearest photo on a fitted plane, cross-faded between the two nearest (…nearest).

All three have numpy/OpenCV implementations registered for every backend ("*"); `nearest` also has a
GL one (server.render.baselines.gl_nearest: the plane homographies in a fragment shader). On the "gl"
backend `ulr` and `videomesh` run the CPU code; frames' stats say which (``implementation``).
"""

from __future__ import annotations

from server.render.baselines.gl_nearest import render_nearest_gl
from server.render.baselines.nearest import render_nearest
from server.render.baselines.ulr import render_ulr
from server.render.baselines.videomesh import render_videomesh
from server.render.engine import register_mode

BASELINE_MODES = ("ulr", "videomesh", "nearest")

register_mode("ulr", "*", render_ulr)
register_mode("videomesh", "*", render_videomesh)
register_mode("nearest", "*", render_nearest)
register_mode("nearest", "gl", render_nearest_gl)
