"""The fleet console: static HTML, CSS and ES modules shipped in ``gfm_service/ui/static``.

The files carry no data and no secrets (the page asks for a token and calls the API with
it), so they are served without auth. ``/ui/`` is the page; ``/ui/<file>`` an asset. A
strict Content-Security-Policy keeps the page on its own origin: no CDN, no inline script.
"""

from __future__ import annotations

import mimetypes
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse, Response

from gfm_service.errors import NotFound

__all__ = ["build_router", "STATIC_DIR"]

STATIC_DIR = Path(__file__).resolve().parent.parent / "ui" / "static"

_HEADERS = {
    "Cache-Control": "no-cache",  # revalidate: an upgraded server's console is picked up at once
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
                               "object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".svg": "image/svg+xml"}


def _asset(root: Path, name: str) -> Path:
    """The file ``name`` under ``root``, or 404 (no traversal out of ``root``, no dotfiles)."""
    path = (root / (name or "index.html")).resolve()
    if root not in path.parents or path.name.startswith(".") or not path.is_file():
        raise NotFound(f"no console asset {name!r}", code="asset_not_found")
    return path


def build_router(root: Path = STATIC_DIR) -> APIRouter:
    """Routes ``/ui`` (redirect), ``/ui/`` and ``/ui/{name}`` serving files of ``root``."""
    router = APIRouter(tags=["console"], include_in_schema=False)
    resolved = root.resolve()

    @router.get("/ui")
    async def console_root() -> Response:
        return RedirectResponse("/ui/", status_code=308)

    @router.get("/ui/{name:path}")
    async def console_asset(name: str) -> Response:
        path = _asset(resolved, name)
        media_type = _TYPES.get(path.suffix) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        return FileResponse(path, media_type=media_type, headers=_HEADERS)

    return router
