"""The CEF campaign service: HTTP API, Celery workers and the ``cef`` client.

State lives in one SQL database (campaigns, shards, content-keyed artifacts, bundle
files), work travels over one broker; a worker anywhere needs only those two URLs.
"""
