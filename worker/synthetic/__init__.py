"""Synthetic street scenes with ground truth (photos, cameras, depth, semantics, novel views).

    from worker.synthetic import load_preset, render_scene
    out = render_scene(load_preset("street"), "/tmp/street", seed=0)
    out.capture.images, out.capture.cameras_json, out.novel.images, ...

See docs/synthetic-scenes.md for the output layout, the world frame and the class ids.
"""

from worker.synthetic.presets import PRESETS, load_preset, load_spec
from worker.synthetic.scene import CLASS_NAMES
from worker.synthetic.simulate import SceneOutput, ViewSet, render_scene
from worker.synthetic.spec import SceneSpec, SpecError

__all__ = [
    "CLASS_NAMES",
    "PRESETS",
    "SceneOutput",
    "SceneSpec",
    "SpecError",
    "ViewSet",
    "load_preset",
    "load_spec",
    "render_scene",
]
