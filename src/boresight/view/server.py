"""The workbench's local web server: a Starlette app over a :class:`~boresight.view.workbench.Workbench`.

Security, because it is a server (docs/view.md):

- it binds 127.0.0.1 unless told otherwise (the CLI warns and insists on the token when it is not);
- every request carries the token: ``?token=`` on the first page (then an HttpOnly, SameSite=Strict cookie
  named for this server's port), the cookie, or an ``X-Boresight-Token`` header; a POST only the header, and
  from a browser only with this server's own Origin (cookies ignore ports: another server on 127.0.0.1 gets
  the cookie, never a way to act); without it, 403;
- the Host header must name this machine (``127.0.0.1``, ``localhost``, ``[::1]`` or the host given) — a DNS
  rebinding page cannot reach it;
- it serves the page's five fixed files and what the workbench computes from the files named on the command
  line — no part of a request path ever reaches the file system;
- a strict Content-Security-Policy (no inline script, no other origin but an optional tile server), request
  bodies ≤ 1 MiB, JSON bodies checked; a malformed request is a 4xx with a message, an unexpected failure a 500
  with one line — never a traceback on the wire, never a dead server.
"""

from __future__ import annotations

import hmac
from importlib import resources
import json
import math
import secrets
import traceback
from urllib.parse import urlsplit

from boresight.errors import BoresightError, InputError, OptionError

__all__ = ["make_app", "new_token", "ALLOWED_HOSTS", "MAX_BODY", "COOKIE"]

#: the Host header names a request may carry (with any port), besides a --host given
ALLOWED_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")
#: the largest request body accepted, bytes
MAX_BODY = 1 << 20
COOKIE = "boresight_view"

_STATIC = {
    "view.js": ("view", "application/javascript; charset=utf-8"),
    "view.css": ("view", "text/css; charset=utf-8"),
    "leaflet.js": ("leaflet", "application/javascript; charset=utf-8"),
    "leaflet.css": ("leaflet", "text/css; charset=utf-8"),
}


def new_token() -> str:
    """A random token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def _asset(folder: str, name: str) -> bytes:
    return (resources.files("boresight") / "data" / folder / name).read_bytes()


def cookie_name(host_header: str) -> str:
    """The token cookie's name for the server the Host header names: one name a port (cookies ignore ports:
    two workbenches on one machine must not overwrite each other's)."""
    port = urlsplit("//" + host_header).port if host_header else None
    return f"{COOKIE}_{port or 80}"


def _host_ok(header: str, extra: tuple) -> bool:
    if not header:
        return False
    host = urlsplit("//" + header).hostname or ""
    if header.startswith("["):
        host = "[" + host + "]"
    return host in ALLOWED_HOSTS or host in extra or host.strip("[]") in extra


def make_app(wb, token: str, *, hosts: tuple = (), tiles: str | None = None):
    """The ASGI app serving *wb* behind *token*; *hosts*: further Host names accepted (``--host``); *tiles*: an
    optional XYZ tile URL template for the map's background (its origin is added to the CSP)."""
    from starlette.applications import Starlette
    from starlette.middleware import Middleware
    from starlette.requests import Request
    from starlette.responses import JSONResponse, Response
    from starlette.routing import Route

    tile_origin = ""
    if tiles:
        parts = urlsplit(tiles)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise OptionError(f"{tiles!r}: expected an http(s) tile URL template", "--tiles")
        tile_origin = f" {parts.scheme}://{parts.netloc}"
    csp = (
        "default-src 'none'; script-src 'self'; style-src 'self'; "
        f"img-src 'self' data: blob:{tile_origin}; connect-src 'self'; "
        "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    )
    headers = {
        "Content-Security-Policy": csp,
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",
        "Cache-Control": "no-store",
    }
    page = _asset("view", "index.html")
    config = json.dumps({"tiles": tiles or ""})

    class Guard:
        """Host check, token check, body limit and error shielding, before any route."""

        def __init__(self, app):
            self.app = app

        async def __call__(self, scope, receive, send):
            if scope["type"] != "http":
                return await self.app(scope, receive, send)
            req = Request(scope)
            try:
                if not _host_ok(req.headers.get("host", ""), hosts):
                    return await _error(
                        421, "this server answers to localhost only (Host header refused)"
                    )(scope, receive, send)
                host = req.headers.get("host", "")
                header = req.headers.get("x-boresight-token") or ""
                if req.method not in ("GET", "HEAD"):
                    # a request that changes something: the token in its header (as Jupyter Server's XSRF
                    # token: a cookie, sent to every server on this host whatever its port, is not enough)
                    # and, from a browser, this server's own origin
                    origin = req.headers.get("origin")
                    site = req.headers.get("sec-fetch-site")
                    if (origin is not None and origin != f"http://{host}") or site not in (
                        None,
                        "same-origin",
                        "none",
                    ):
                        return await _error(
                            403, f"a request from another origin ({origin or site}) is refused"
                        )(scope, receive, send)
                    given = header
                else:
                    given = (
                        req.query_params.get("token")
                        or req.cookies.get(cookie_name(host))
                        or header
                        or ""
                    )
                if not hmac.compare_digest(given.encode(), token.encode()):
                    return await _error(
                        403,
                        "a token is needed: open the URL boresight view printed"
                        + (
                            ""
                            if req.method in ("GET", "HEAD")
                            else " (POST: X-Boresight-Token header)"
                        ),
                    )(scope, receive, send)
                length = req.headers.get("content-length")
                if length is not None and (not length.isdigit() or int(length) > MAX_BODY):
                    return await _error(413, f"request body over {MAX_BODY} bytes")(
                        scope, receive, send
                    )
            except Exception:  # a request malformed beyond parsing
                return await _error(400, "malformed request")(scope, receive, send)

            async def send_with_headers(message):
                if message["type"] == "http.response.start":
                    raw = list(message.get("headers", []))
                    names = {k.lower() for k, _ in raw}
                    for k, v in headers.items():
                        if k.lower().encode() not in names:
                            raw.append((k.lower().encode(), v.encode()))
                    message["headers"] = raw
                await send(message)

            await self.app(scope, receive, send_with_headers)

    def _error(status: int, message: str):
        return JSONResponse({"error": message}, status_code=status, headers=headers)

    async def body(request) -> dict:
        data = b""
        async for chunk in request.stream():
            data += chunk
            if len(data) > MAX_BODY:
                raise InputError(f"request body over {MAX_BODY} bytes")
        try:
            doc = json.loads(data or b"{}")
        except (ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"the body is not JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise InputError("the body must be a JSON object")
        return doc

    def shown(v) -> str:
        text = repr(v)
        return text if len(text) <= 40 else text[:37] + "…"

    def number(doc, key, required=True):
        v = doc.get(key)
        if v is None and not required:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{key}={shown(v)}: expected a number")
        # a finite number of a sensible size (a 400-digit integer is no pixel, no coordinate)
        if isinstance(v, int) and abs(v) > 10**15 or not math.isfinite(float(v)):
            raise InputError(f"{key}={shown(v)}: expected a finite number")
        return float(v) if isinstance(v, int) else v

    def integer(doc, key):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 2**31:
            raise InputError(f"{key}={shown(v)}: expected an integer")
        return v

    def picks(doc, key, most=2000, least=0):
        v = doc.get(key)
        if not isinstance(v, list) or not all(isinstance(p, dict) for p in v):
            raise InputError(f"{key}: expected a list of objects")
        if len(v) > most:
            raise InputError(f"{key}: at most {most} entries")
        if len(v) < least:
            raise InputError(f"{key}: at least {least} entries")
        for p in v:
            integer(p, "frame")
            number(p, "u")
            number(p, "v")
        return v

    def route(fn):
        async def endpoint(request):
            from starlette.concurrency import run_in_threadpool

            try:
                return await fn(request, run_in_threadpool)
            except (InputError, OptionError) as exc:
                return JSONResponse({"error": str(exc)}, status_code=422)
            except BoresightError as exc:
                return JSONResponse({"error": str(exc)}, status_code=422)
            except Exception as exc:  # never a traceback on the wire, never a dead server
                traceback.print_exc()
                return JSONResponse(
                    {"error": f"internal error: {type(exc).__name__}"}, status_code=500
                )

        return endpoint

    async def index(request, run):
        r = Response(page, media_type="text/html; charset=utf-8")
        if request.query_params.get("token"):
            r.set_cookie(
                cookie_name(request.headers.get("host", "")),
                token,
                httponly=True,
                samesite="strict",
                path="/",
            )
        return r

    async def static(request, run):
        name = request.path_params["name"]
        if name not in _STATIC:
            return JSONResponse({"error": "not found"}, status_code=404)
        folder, media = _STATIC[name]
        return Response(_asset(folder, name), media_type=media)

    async def meta(request, run):
        m = await run(wb.meta)
        m["config"] = json.loads(config)
        return JSONResponse(m)

    def frame_number(request) -> int:
        text = request.path_params["n"]
        if (
            not (text.isascii() and text.isdigit()) or len(text) > 9
        ):  # "²", "١": digits, not ASCII ones
            raise InputError(f"frame {text!r}: expected a frame number")
        return int(text)

    async def frame_jpeg(request, run):
        data = await run(wb.frame_jpeg, frame_number(request))
        return Response(
            data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=3600"}
        )

    async def frame_info(request, run):
        return JSONResponse(await run(wb.frame_info, frame_number(request)))

    async def frame_ortho(request, run):
        png, bounds = await run(wb.frame_ortho, frame_number(request))
        return Response(png, media_type="image/png", headers={"X-Bounds": json.dumps(bounds)})

    async def hillshade(request, run):
        got = await run(wb.hillshade)
        if got is None:
            return JSONResponse({"error": "no DEM"}, status_code=404)
        return Response(got[0], media_type="image/png", headers={"X-Bounds": json.dumps(got[1])})

    async def hillshade_bounds(request, run):
        got = await run(wb.hillshade)
        return JSONResponse({"bounds": got[1] if got else None})

    async def locate(request, run):
        d = await body(request)
        return JSONResponse(
            await run(wb.locate, integer(d, "frame"), number(d, "u"), number(d, "v"))
        )

    async def project(request, run):
        d = await body(request)
        args = (integer(d, "frame"), number(d, "lat"), number(d, "lon"), number(d, "h", False))
        return JSONResponse(await run(wb.project, *args))

    async def distance(request, run):
        d = await body(request)
        points = picks(d, "points")
        if len(points) != 2:
            raise InputError("points: give exactly two picks")
        a, b = points
        pa = await run(wb.locate, a["frame"], a["u"], a["v"])
        pb = await run(wb.locate, b["frame"], b["u"], b["v"])
        return JSONResponse(await run(wb.distance, pa, pb))

    async def triangulate(request, run):
        d = await body(request)
        return JSONResponse(await run(wb.triangulate, picks(d, "looks", least=2)))

    async def export(request, run):
        fmt = request.path_params["fmt"]
        d = await body(request)
        data, media = await run(wb.export, picks(d, "points"), fmt)
        name = f"boresight-points.{fmt}"
        return Response(
            data,
            media_type=media,
            headers={"Content-Disposition": f'attachment; filename="{name}"'},
        )

    def gcp_list(d):
        gcps = picks(d, "gcps", most=500, least=1)
        for g in gcps:
            number(g, "lat")
            number(g, "lon")
            number(g, "h", False)
            number(g, "h_msl", False)
            for key in ("sigma_px", "gcp_sigma_horizontal_m", "gcp_sigma_vertical_m"):
                number(g, key, False)
            pg = g.get("pose_group")
            if pg is not None and not (isinstance(pg, str) and len(pg) <= 64):
                raise InputError(f"pose_group={shown(pg)}: expected a short text")
        return gcps

    async def calibrate(request, run):
        d = await body(request)
        free = d.get("free")
        from boresight.parameters import BY_NAME

        names = [x.strip() for x in free.split(",")] if isinstance(free, str) else []
        if not names or not all(n in BY_NAME for n in names):
            raise InputError(
                f"free={shown(free)}: expected parameter names, comma-separated, of "
                f"{', '.join(BY_NAME)}"
            )
        method, loss = d.get("method", "nonlinear"), d.get("loss", "linear")
        if method not in ("nonlinear", "linear") or loss not in (
            "linear",
            "huber",
            "soft_l1",
            "cauchy",
        ):
            raise InputError(
                f"method={method!r}, loss={loss!r}: not an estimator/loss boresight calibrate has"
            )
        return JSONResponse(await run(wb.calibrate, gcp_list(d), free, method, loss))

    async def observations(request, run):
        d = await body(request)
        text = await run(wb.observations_csv, gcp_list(d))
        return Response(
            text, media_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="gcps.csv"'},
        )  # fmt: skip

    async def tracks(request, run):
        return JSONResponse(await run(wb.tracks))

    async def register(request, run):
        d = await body(request)
        return JSONResponse(await run(wb.register, integer(d, "frame")))

    async def favicon(request, run):
        return Response(b"", status_code=204)

    routes = [
        Route("/", route(index)),
        Route("/favicon.ico", route(favicon)),
        Route("/static/{name}", route(static)),
        Route("/api/meta", route(meta)),
        Route("/api/frame/{n}.jpg", route(frame_jpeg)),
        Route("/api/frame/{n}/info", route(frame_info)),
        Route("/api/frame/{n}/ortho.png", route(frame_ortho)),
        Route("/api/hillshade.png", route(hillshade)),
        Route("/api/hillshade", route(hillshade_bounds)),
        Route("/api/locate", route(locate), methods=["POST"]),
        Route("/api/project", route(project), methods=["POST"]),
        Route("/api/distance", route(distance), methods=["POST"]),
        Route("/api/triangulate", route(triangulate), methods=["POST"]),
        Route("/api/export/{fmt}", route(export), methods=["POST"]),
        Route("/api/calibrate", route(calibrate), methods=["POST"]),
        Route("/api/observations.csv", route(observations), methods=["POST"]),
        Route("/api/register", route(register), methods=["POST"]),
        Route("/api/tracks", route(tracks)),
    ]

    async def not_found(request, exc):
        code = getattr(exc, "status_code", 404)
        return JSONResponse({"error": getattr(exc, "detail", "not found")}, status_code=code)

    return Starlette(
        routes=routes,
        middleware=[Middleware(Guard)],
        exception_handlers={404: not_found, 405: not_found},
    )
