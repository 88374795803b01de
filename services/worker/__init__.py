"""``cef-worker``: Celery workers that run campaign steps (see ``pipeline``)."""
