"""A 4096² frame on the reference backend (benchmark, not in the default run: minutes on the 2-core
machine): tiled (render/tiles.py), the render worker's peak RSS stays under 2 GB and the memory is
given back. The GL backend's 4096² case and the reference backend's at 2560×1080 run by default
(tests/render/test_tiles.py).

    .venv/bin/pytest -m bench -s tests/bench/test_large_frames.py
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.render.test_tiles import check_memory, render_in_child


@pytest.mark.bench
@pytest.mark.timeout(1800)
def test_a_4096_frame_on_the_reference_backend_stays_under_2_gb_and_gives_the_memory_back(tmp_path: Path):
    """Measured: peak 1067 MB, 6 MB kept, 157 s (single pass before tiling: peak 5968 MB, 200 s)."""
    check_memory(render_in_child("reference", 4096, 4096, tmp_path, timeout=1800))
