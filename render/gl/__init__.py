"""The moderngl backend: the shared EGL context (`context`), per-renderer GPU resources (`resources`),
the passes and their shaders (`passes`, `shaders/`) and the "ours" modes on the GPU (`ours`)."""
