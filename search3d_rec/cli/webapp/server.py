"""The local web page of `search3d-rec app`: a FastAPI application over one `QuerySession`.

Routes: `/` the page (Jinja2 template, autoescaped), `/static/*` its script and style, `POST /api/query`
one question (JSON in and out), `/api/crop/{object|segment}/{id}` a hit's best-view crop, `/viewer/*` the
rerun-sdk web viewer's own files, passed through from the local `rerun --serve-web` (its page without the
web-font links, so nothing is fetched from outside).

Safe by default: the page takes no paths (ids and fixed choices only); questions are at most `max_chars`
characters, request bodies at most `MAX_BODY` bytes, and each client may ask `RateLimiter`'s burst, then a
few per second; the page inserts every text with `textContent` under a Content-Security-Policy without
inline scripts, so a question holding markup shows as text. Requests must name this host (no DNS
rebinding) and a question must come from this page's origin.
"""

from __future__ import annotations

import re
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, ConfigDict, Field
from starlette.middleware.trustedhost import TrustedHostMiddleware

from search3d_rec.cli.common import result_json
from search3d_rec.cli.session import MAX_TOP, QuerySession, Settings
from search3d_rec.cli.webapp.limits import RateLimiter
from search3d_rec.errors import InputError

HERE = Path(__file__).resolve().parent
MAX_CHARS = 500
MAX_BODY = 16 * 1024
VIEWER_PATH = re.compile(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9]+)*")  # a file name at the viewer's root, no folders
FONT_LINK = re.compile(r"<link[^>]*https://fonts\.(?:googleapis|gstatic)\.com[^>]*>", re.IGNORECASE)
PAGE_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; frame-src 'self'; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'self'"
)
LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")


@dataclass
class ViewerLink:
    """Where the page finds the web viewer: its files (loopback, passed through) and its gRPC proxy port."""

    web_url: str
    grpc_port: int


class Question(BaseModel):
    """One question from the page: text and fixed choices, nothing else (no paths, no other fields)."""

    model_config = ConfigDict(extra="forbid")

    query: str
    level: Literal["auto", "object", "segment"] | None = None
    mode: Literal["avg", "max", "segment"] | None = None
    top: int | None = Field(default=None, ge=1, le=MAX_TOP)


def create_app(
    session: QuerySession,
    *,
    crops=None,
    viewer: ViewerLink | None = None,
    limiter: RateLimiter | None = None,
    hosts: list[str] | None = None,
    title: str = "",
    max_chars: int = MAX_CHARS,
) -> FastAPI:
    """The application. `crops`: a `crops.BestViewCrops` (or None); `hosts`: the Host names accepted
    besides loopback (the --host given)."""
    limiter = limiter or RateLimiter()
    app = FastAPI(title="search3d-rec", docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=[*LOOPBACK, *(hosts or [])])
    templates = Jinja2Templates(directory=str(HERE / "templates"))  # autoescape on for .html
    app.mount("/static", StaticFiles(directory=str(HERE / "static")), name="static")
    defaults = session.settings

    @app.middleware("http")
    async def guard(request: Request, call_next):
        if request.method == "POST":
            length = request.headers.get("content-length")
            if length is None or not length.isdigit():
                return _error(411, "send the question with a Content-Length")
            if int(length) > MAX_BODY:
                return _error(413, f"the request is {length} bytes; at most {MAX_BODY} are read")
            origin = request.headers.get("origin")
            if origin and urlsplit(origin).netloc != request.headers.get("host", ""):
                return _error(403, "questions are accepted from this page only")
        response = await call_next(request)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "no-referrer")
        if not request.url.path.startswith("/viewer/"):
            response.headers.setdefault("Content-Security-Policy", PAGE_CSP)
        return response

    @app.exception_handler(RequestValidationError)
    async def bad_request(request: Request, exc: RequestValidationError):
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ())[1:]) or "request"
        return _error(422, f"{where}: {first.get('msg', 'invalid')}")

    @app.get("/")
    def page(request: Request):
        scene = session.scene
        context = {
            "title": title or "scene",
            "objects": session.hierarchy.num_objects,
            "segments": session.hierarchy.num_segments,
            "encoder": getattr(session.encoder, "name", ""),
            "defaults": defaults,
            "levels": ("auto", "object", "segment"),
            "modes": ("avg", "max", "segment"),
            "max_top": MAX_TOP,
            "max_chars": max_chars,
            "grpc_port": viewer.grpc_port if viewer else "",
            "crops": bool(crops is not None and crops.available),
            "vocabulary": len(session.vocabulary()),
            "version": getattr(scene, "format_version", ""),
        }
        return templates.TemplateResponse(request, "index.html", context)

    @app.post("/api/query")
    def ask(question: Question, request: Request):
        client = request.client.host if request.client else "?"
        allowed, wait = limiter.allow(client)
        if not allowed:
            return _error(429, f"too many questions; ask again in {wait:.1f} s", {"Retry-After": f"{wait:.0f}"})
        text = question.query.strip()
        if len(text) > max_chars:
            return _error(413, f"the question is {len(text)} characters long; at most {max_chars} are read")
        settings = Settings(
            question.level or defaults.level, question.mode or defaults.mode, question.top or defaults.top
        )
        try:
            answer = session.ask(text, settings)
        except InputError as err:
            return _error(400, str(err))
        out = result_json(answer.result)
        for hit in out["hits"]:
            frame = crops.view_frame(hit["kind"], hit["id"]) if crops is not None else -1
            hit["view_frame"] = frame
            hit["crop"] = f"/api/crop/{hit['kind']}/{hit['id']}" if frame >= 0 and crops.available else None
        out.update(
            index=answer.index,
            level=settings.level,
            mode=settings.mode,
            top=settings.top,
            timings_ms={k: round(v, 2) for k, v in answer.timings_ms.items()},
        )
        return out

    @app.get("/api/crop/{kind}/{item}")
    def crop(kind: Literal["object", "segment"], item: int):
        jpeg = crops.crop(kind, item) if crops is not None and item >= 0 else None
        if jpeg is None:
            return _error(404, f"no best-view crop of {kind} {item}")
        return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "max-age=600"})

    @app.get("/viewer/{name}")
    def viewer_file(name: str, request: Request):
        if viewer is None or not VIEWER_PATH.fullmatch(name):
            return _error(404, "no such viewer file")
        try:
            upstream = urllib.request.urlopen(f"{viewer.web_url}/{name}", timeout=30)  # noqa: S310 - loopback
        except (urllib.error.URLError, OSError) as err:
            return _error(502, f"the web viewer is not answering ({err})")
        media = upstream.headers.get("Content-Type", "application/octet-stream")
        if name == "index.html":
            body = FONT_LINK.sub("", upstream.read().decode("utf-8"))
            upstream.close()
            host = urlsplit(f"//{request.headers.get('host', '127.0.0.1')}").hostname or "127.0.0.1"
            host = f"[{host}]" if ":" in host else host
            csp = (
                "default-src 'self'; script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'; "
                "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
                f"worker-src 'self' blob:; connect-src 'self' http://{host}:{viewer.grpc_port}; "
                "object-src 'none'; base-uri 'none'; frame-ancestors 'self'"
            )
            return Response(body, media_type="text/html", headers={"Content-Security-Policy": csp})

        def chunks():
            with upstream:
                while block := upstream.read(1 << 20):
                    yield block

        return StreamingResponse(chunks(), media_type=media, headers={"Cache-Control": "max-age=3600"})

    return app


def _error(status: int, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=headers)
