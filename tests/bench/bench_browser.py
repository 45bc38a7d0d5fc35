"""The browser client's speed in a real headless Chromium against a real `ibr serve` (benchmark, not in
the default run; the functional browser tests are tests/client/test_browser_walkthrough.py).

    .venv/bin/pytest -m bench tests/bench/bench_browser.py -s     # asserts the bars, prints the numbers

The synthetic `tiny` street is uploaded over REST and built by the embedded worker, then the page
walks with W held for 1 s at the walking page size (tests/client/browser.py WALK_VIEWPORT), then the
server is restarted underneath it. Bars (issue 6):
- ≥ 10 frames received while W is held for 1 s (frames while moving are rendered at half size);
- after the server listens again, the socket reopens in < 5 s (the client's backoff is capped at 1 s)
  and the first frame follows the new scene_info in < 5 s (loading the package is the server's part).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.client.browser import (
    CHROMIUM,
    TOKEN,
    WALK_VIEWPORT,
    LiveServer,
    chromium_page,
    open_viewer,
    viewer_state,
    wait_idle,
)
from tests.server.live import follow_events, free_port, synth_scene, upload_scene

MIN_FRAMES_PER_S = 10
MAX_RECONNECT_S = 5.0
MAX_FIRST_FRAME_AFTER_SCENE_S = 5.0


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, Any]]:
    """A server with the tiny street built, and a page showing it in the viewer."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if not CHROMIUM.exists():
        pytest.skip("no /usr/bin/chromium (apt-get install chromium)")
    root = tmp_path_factory.mktemp("bench-browser")
    scene = synth_scene(root / "tiny")
    server = LiveServer(port=free_port(), storage=root / "storage", log_dir=root)
    server.start()
    try:
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"},
                          timeout=120) as c:
            photoset = upload_scene(c, scene)
            job = c.post("/v1/jobs", json={"photoset_id": photoset["id"]}).json()
            final = follow_events(c, job["id"])[-1]
        assert final["state"] == "succeeded", (final, server.log_tail())
        with chromium_page(sync_api, root / "chromium-profile", WALK_VIEWPORT) as page:
            page.goto(f"{server.url}/?token={TOKEN}")
            page.wait_for_selector(f"#dataset-list li[data-dataset-id='{final['dataset_id']}']")
            open_viewer(page, final["dataset_id"])
            yield server, page
    finally:
        server.stop()


@pytest.mark.bench
def test_at_least_10_frames_while_walking_for_1_s(walk: tuple[LiveServer, Any]) -> None:
    _, page = walk
    wait_idle(page)
    start = viewer_state(page)
    page.locator("#frame-canvas").focus()
    page.keyboard.down("w")
    page.wait_for_timeout(1000)
    page.keyboard.up("w")
    moving = viewer_state(page)
    frames = moving["frames"] - start["frames"]
    print(f"walk: {frames} frames while W was held for 1 s; HUD {moving['hud']}")
    log = page.evaluate("[window.ibr.viewer.frameLog, window.ibr.viewer.lastSentSeq]")
    assert frames >= MIN_FRAMES_PER_S, f"only {frames} frames in 1 s; recent frames, last seq: {log}"


@pytest.mark.bench
def test_reconnects_within_5_s_of_a_server_restart(walk: tuple[LiveServer, Any]) -> None:
    server, page = walk
    wait_idle(page)
    before = viewer_state(page)
    server.stop()
    page.wait_for_function("!document.getElementById('disconnected').hidden", timeout=10_000)
    listening = server.start()
    page.wait_for_function("window.ibr.viewer.connState === 'open'", timeout=30_000, polling=20)
    reconnected_s = time.monotonic() - listening
    page.wait_for_function("window.ibr.viewer.connState === 'open' && !window.ibr.viewer.awaitingScene",
                           timeout=30_000, polling=20)
    scene_s = time.monotonic() - listening
    page.wait_for_function(f"window.ibr.viewer.framesReceived > {before['frames']}",
                           timeout=30_000, polling=20)
    resumed_s = time.monotonic() - listening
    after = viewer_state(page)
    timings = (f"after the server listened again: reconnected {reconnected_s:.2f} s, "
               f"scene_info {scene_s:.2f} s (the server loads the package), first frame {resumed_s:.2f} s "
               f"(render {after['header']['timings']['render_ms']:.0f} ms)")
    print(timings)
    assert reconnected_s < MAX_RECONNECT_S, timings
    assert resumed_s - scene_s < MAX_FIRST_FRAME_AFTER_SCENE_S, timings
