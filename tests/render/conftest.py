"""Fixtures of the render tests: the synthetic two-plane scene (tests/render/synthetic_scene.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import synthetic_scene  # noqa: E402

from proto.package import Package  # noqa: E402


@pytest.fixture(scope="session")
def scene_package() -> Package:
    """Five input cameras 0.3 apart at z = 0 looking at a façade (z = 6) with a panel in front (z = 4)."""
    return synthetic_scene.make_package()


@pytest.fixture(scope="session")
def reference_renderer(scene_package: Package):  # noqa: ANN201
    from render.engine import create_renderer

    return create_renderer(scene_package, backend="reference")


@pytest.fixture(scope="session")
def gl_renderer(scene_package: Package):  # noqa: ANN201
    from render.engine import create_renderer

    try:
        from render.gl.context import GLUnavailableError, get_context

        get_context()
    except GLUnavailableError as e:  # pragma: no cover - machines without Mesa EGL
        pytest.skip(f"no OpenGL: {e}")
    renderer = create_renderer(scene_package, backend="gl")
    yield renderer
    renderer.close()
