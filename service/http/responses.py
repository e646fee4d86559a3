"""Response classes and security headers shared by the routes: the SVG media type and the three CSPs."""

from __future__ import annotations

from fastapi import Response

SVG_MEDIA_TYPE = "image/svg+xml"

STATIC_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".json": "application/json",
    ".svg": SVG_MEDIA_TYPE,
}
"""Media type by file suffix, fixed here rather than guessed from the host's mime.types."""

PAGE_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; "
    "connect-src 'self'; form-action 'none'; frame-ancestors 'none'; base-uri 'self'"
)
"""The page may load and talk to its own origin only: no CDN, no external fonts, no inline script."""

DOCS_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
    "connect-src 'self'; form-action 'none'; frame-ancestors 'none'; base-uri 'self'"
)
"""/docs loads Swagger UI from this origin only (which sets inline styles and draws icons as data: URIs)."""

SVG_CSP = "default-src 'none'; style-src 'unsafe-inline'; frame-ancestors 'self'"
"""A plan picture opened on its own runs nothing (it has no script; this makes sure)."""


class SvgResponse(Response):
    """A response carrying an SVG document (``image/svg+xml``)."""

    media_type = SVG_MEDIA_TYPE
