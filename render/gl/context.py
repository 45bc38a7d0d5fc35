"""The one OpenGL context of the process: standalone EGL (headless; Mesa llvmpipe on CPU machines).

Every renderer and session shares it. GL contexts are not thread-safe, so every use must hold
`gl_lock()` (re-entrant); the engine takes it around each GL mode call. The context is created on
first use and made current on the calling thread inside the lock.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import moderngl

log = logging.getLogger(__name__)

_lock = threading.RLock()
_ctx: moderngl.Context | None = None


class GLUnavailableError(RuntimeError):
    """No OpenGL 4.3+ context could be created (no EGL / Mesa libraries)."""


def get_context() -> moderngl.Context:
    """The shared context (created on first call). Call with `gl_lock()` held."""
    global _ctx
    with _lock:
        if _ctx is None:
            try:
                ctx = moderngl.create_context(standalone=True, backend="egl", require=330)  # type: ignore[arg-type]
            except Exception as e:
                raise GLUnavailableError(
                    f"cannot create a standalone EGL OpenGL context ({e}); install Mesa EGL "
                    "(libegl1, libgl1-mesa-dri) or use the 'reference' backend"
                ) from e
            log.info("GL context: %s, OpenGL %s", ctx.info.get("GL_RENDERER"), ctx.version_code)
            _ctx = ctx
        return _ctx


@contextmanager
def gl_lock() -> Iterator[moderngl.Context]:
    """Hold the process-wide GL lock with the shared context current; yields the context."""
    with _lock:
        ctx = get_context()
        # EGL contexts are current per thread: make it current on this one
        ctx.__enter__()
        try:
            yield ctx
        finally:
            ctx.__exit__(None, None, None)
