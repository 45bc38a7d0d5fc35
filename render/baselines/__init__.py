"""Baseline render modes for side-by-side comparison with "ours" (listed in render.modes).

- `ulr`: unstructured lumigraph on the package's Poisson proxy mesh (render.baselines.ulr);
- `videomesh`: direct 3D reprojection of each image's triangulated depth samples (…videomesh);
- `nearest`: nearest photo on a fitted plane, cross-faded between the two nearest (…nearest).

All three have numpy/OpenCV implementations for every backend; `nearest` also has a GL one
(render.baselines.gl_nearest: the plane homographies in a fragment shader). On the "gl" backend `ulr`
and `videomesh` run the CPU code; frames' stats say which (``implementation``).
"""
