"""HTTP rules every answer follows, as one ASGI middleware in front of the routes.

- **No redirect built from the Host header.** Starlette redirects ``/v1/jobs/`` to an absolute URL
  made of the request's ``Host`` (``Host: evil.example`` -> ``location: http://evil.example/...``).
  Slash redirects are off (``create_app``) and a trailing slash is dropped before routing instead,
  so ``/v1/jobs/`` is answered as ``/v1/jobs``, with no redirect at all.
- **HEAD wherever GET.** FastAPI routes answer only the methods they declare. A HEAD that no route
  takes is run as its GET with the body left out (uvicorn sends no body for HEAD either way; the
  headers, ``Content-Length`` included, are the GET's). Routes that take HEAD themselves (the archive,
  static files) answer it without reading their files.
- **Security headers on HTML.** The web page and the job report load nothing from elsewhere, so a
  strict ``Content-Security-Policy`` costs nothing and blunts any injected markup; ``nosniff`` and
  ``frame-ancestors``/``X-Frame-Options`` stop content sniffing and framing (click-jacking).
"""

from __future__ import annotations

from starlette.routing import Match, Router
from starlette.types import ASGIApp, Message, Receive, Scope, Send

# blob: for the page's previews and downloads (object URLs), data: for the report's inline figures;
# inline styles for the report's <style>; no inline script anywhere.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "media-src 'self' blob:; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
       "frame-ancestors 'none'")
HTML_HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
                (b"x-frame-options", b"DENY"), (b"referrer-policy", b"no-referrer")]


class HttpRules:
    """The middleware; ``router``'s routes decide which HEADs are native."""

    def __init__(self, app: ASGIApp, router: Router):
        self.app = app
        self.router = router

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope["path"]
        if len(path) > 1 and path.endswith("/") and not path.startswith("/web/"):
            raw = scope.get("raw_path") or path.encode()
            scope = dict(scope, path=path.rstrip("/") or "/", raw_path=raw.rstrip(b"/") or b"/")
        head = scope["method"] == "HEAD" and not self._takes_head(scope)
        if head:
            scope = dict(scope, method="GET")

        async def send_wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                ctype = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                if ctype.startswith(b"text/html"):
                    names = {k.lower() for k, _ in headers}
                    headers += [(k, v) for k, v in HTML_HEADERS if k not in names]
                    message = dict(message, headers=headers)
            elif head and message["type"] == "http.response.body":
                message = dict(message, body=b"")
            await send(message)

        await self.app(scope, receive, send_wrapped)

    def _takes_head(self, scope: Scope) -> bool:
        return any(r.matches(scope)[0] is Match.FULL for r in self.router.routes)
