"""The HTTP API of tuner (FastAPI)."""
