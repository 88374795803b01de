"""``cef``: the HTTP client library (:class:`CefClient`) and its command line."""

from .api import CefClient, CefError

__all__ = ["CefClient", "CefError"]
