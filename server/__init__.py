"""The service: FastAPI app (REST + websockets), render sessions and the render engine."""
