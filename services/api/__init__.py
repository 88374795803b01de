"""``cef-api``: the FastAPI app under ``/v1``."""
