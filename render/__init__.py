"""The render engine: package + pose → frame (entry point `render.engine.create_renderer`; modes listed
in `render.modes`, shared types in `render.types`). Knows neither the build nor HTTP."""
