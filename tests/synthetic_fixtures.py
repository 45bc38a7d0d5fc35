"""Session-scoped synthetic scenes for tests in any area (rendered once per pytest session).

Use from a test module (or a conftest.py of your own area):

    pytest_plugins = ["synthetic_fixtures"]   # this exact name everywhere (tests/ is on sys.path)

    def test_something(synthetic_tiny):           # a worker.synthetic.SceneOutput
        photos = synthetic_tiny.capture.images     # list[Path] of JPEGs
        cams = synthetic_tiny.capture.cameras_json # Path to cameras.json
        depth = synthetic_tiny.capture.depth       # list[Path] of float32 .npy (metres)
        novel = synthetic_tiny.novel               # held-out views, same fields

Treat the folders as read-only: they are shared by every test in the session.
"""

from __future__ import annotations

import pytest

from worker.synthetic import SceneOutput, load_preset, render_scene


def _render(tmp_path_factory: pytest.TempPathFactory, preset: str, seed: int = 0) -> SceneOutput:
    return render_scene(
        load_preset(preset), tmp_path_factory.mktemp(f"synthetic-{preset}"), seed=seed, preset=preset
    )


@pytest.fixture(scope="session")
def synthetic_street(tmp_path_factory: pytest.TempPathFactory) -> SceneOutput:
    """Preset `street` (12 photos 768×512, trees, cars, poles, no sky), seed 0."""
    return _render(tmp_path_factory, "street")


@pytest.fixture(scope="session")
def synthetic_sky(tmp_path_factory: pytest.TempPathFactory) -> SceneOutput:
    """Preset `street-sky` (as `street`, low buildings, cameras pitched up: sky at the top), seed 0."""
    return _render(tmp_path_factory, "street-sky")


@pytest.fixture(scope="session")
def synthetic_plain(tmp_path_factory: pytest.TempPathFactory) -> SceneOutput:
    """Preset `street-plain` (façades + ground only, no noise/exposure change), seed 0."""
    return _render(tmp_path_factory, "street-plain")


@pytest.fixture(scope="session")
def synthetic_tiny(tmp_path_factory: pytest.TempPathFactory) -> SceneOutput:
    """Preset `tiny` (6 photos 384×256, façades + ground + one car), seed 0."""
    return _render(tmp_path_factory, "tiny")
