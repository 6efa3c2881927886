"""The UI's front door: an authenticating gateway in front of viser, which has no login.

Without it, any websocket client with any `Origin` could connect to the UI and press buttons
(a forged client queued an export into a folder it chose); on 127.0.0.1 that still means any
local process, and any web page the operator opens (cross-site websocket hijacking). So viser
listens on an internal loopback port, and this gateway listens on the public one:

- `GET /?token=T` with the server's token sets an HttpOnly, SameSite=Strict cookie for this
  port and redirects to `/` (the token leaves the address bar, as in Jupyter);
  `&operator=NAME` signs in as that operator: a short-lived cookie the page's script
  (`ui.js`) moves into this browser's stored annotator name, so the name prompt is skipped;
- any other HTTP request needs that cookie: the viser client page (with our small script
  `/hazardnav/ui.js` added) is served to it, a 401 page explaining the link to anyone else;
- a websocket upgrade needs the cookie AND an `Origin` of this very host and port; anything
  else is refused in the handshake, before a single byte of the UI is sent. An accepted one
  is relayed to viser with a second secret, the gateway secret, in a header;
- viser itself refuses every connection without the gateway secret (`guard_viser`), so a
  local process that finds the internal port gets nothing either.

Tokens are compared with `hmac.compare_digest`; they are `secrets.token_urlsafe` strings. No
home-made crypto: the only secrets are random strings, the only check an equality.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import hmac
import http
import logging
import secrets
import threading
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, quote, urlsplit

import viser
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

log = logging.getLogger("hazardnav.ui")

GATEWAY_HEADER = "X-Hazardnav-Gateway"
SCRIPT_PATH = "/hazardnav/ui.js"
MAX_MESSAGE = 50 * 1024 * 1024  # viser's own websocket limit
LOOPBACK = ("127.0.0.1", "localhost", "::1")
MAX_OPERATOR = 64  # characters of an operator name from the login link
_CLIENT_BUILD = Path(viser.__file__).resolve().parent / "client" / "build"
_SCRIPT_FILE = Path(__file__).with_name("ui.js")

_REFUSED_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>hazardnav</title></head>
<body style="font-family: sans-serif; margin: 3em; max-width: 40em">
<h2>hazardnav: this page needs its access link</h2>
<p>{reason}</p>
<p>Open the link that <code>hazardnav serve</code> (or <code>make demo</code>) printed when it
started: it ends in <code>?token=...</code>. The token keeps other programs and web pages on
this machine or network from driving the UI.</p></body></html>"""


def operator_problem(name: str | None) -> str | None:
    """Why a login link's `operator=` value is refused (None: fine, or absent)."""
    if name is None:
        return None
    name = name.strip()
    if not name:
        return "The link's operator= is empty: give a name, or leave operator= out."
    if len(name) > MAX_OPERATOR:
        return f"The link's operator= is {len(name)} characters; at most {MAX_OPERATOR}."
    if not name.isprintable():
        return "The link's operator= holds control characters."
    return None


def new_token() -> str:
    """A fresh random access token (URL-safe)."""
    return secrets.token_urlsafe(24)


def _same(a: str | None, b: str) -> bool:
    return a is not None and hmac.compare_digest(a.encode(), b.encode())


def _cookies(headers: Headers) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in headers.get_all("Cookie"):
        for part in line.split(";"):
            name, sep, value = part.strip().partition("=")
            if sep:
                out[name] = value
    return out


def _html(status: http.HTTPStatus, body: str,
          extra: list[tuple[str, str]] | None = None) -> Response:
    data = body.encode()
    headers = Headers({"Content-Type": "text/html; charset=utf-8",
                       "Content-Length": str(len(data)), "Cache-Control": "no-store"})
    for k, v in extra or []:  # a list: a login sets two cookies (two Set-Cookie headers)
        headers[k] = v
    return Response(status.value, status.phrase, headers, data)


class Gateway:
    """Serves the viser client and relays websockets to viser, for holders of the token.

    `token=None` turns the check off (only on a loopback host; `serve --no-token`)."""

    def __init__(self, *, upstream_port: int, host: str, port: int, token: str | None,
                 gateway_secret: str) -> None:
        if token is None and host not in LOOPBACK:
            from labeling.errors import HazardnavError

            raise HazardnavError(f"--no-token is only allowed on a loopback host, not {host!r}")
        self.upstream_port = upstream_port
        self.host = host
        self.requested_port = port
        self.token = token
        self.gateway_secret = gateway_secret
        self.port = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._files: dict[str, tuple[bytes, bytes, str]] = {}

    # ---- lifecycle ------------------------------------------------------------------------
    @property
    def cookie_name(self) -> str:
        # per port: browsers share cookies between the ports of one host
        return f"hazardnav_token_{self.port}"

    @property
    def operator_cookie(self) -> str:
        """Carries `?operator=` from the login link to the page (read once by ui.js)."""
        return f"hazardnav_operator_{self.port}"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="ui-gateway", daemon=True)
        self._thread.start()
        self._ready.wait(timeout=30)
        if self._error is not None:
            raise self._error
        if not self.port:
            raise RuntimeError("the UI gateway did not start within 30 s")

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as e:  # noqa: BLE001 - reported to start()
            self._error = e
            self._ready.set()

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        port = self.requested_port
        for _ in range(200):  # like viser: the next free port when this one is taken
            try:
                server = await serve(
                    self._relay, self.host, port, process_request=self._check,
                    max_size=MAX_MESSAGE, compression=None, ping_interval=None,
                    select_subprotocol=lambda _c, offered: next(
                        (p for p in offered if p.startswith("viser-v")), None),
                )
            except OSError:
                port += 1
                continue
            async with server:
                self.port = server.sockets[0].getsockname()[1]
                self._ready.set()
                await self._stop.wait()
            return
        raise OSError(f"no free port from {self.requested_port} to {port}")

    # ---- who gets in ----------------------------------------------------------------------
    def _authorised(self, request: Request) -> bool:
        if self.token is None:
            return True
        return _same(_cookies(request.headers).get(self.cookie_name), self.token)

    def _same_origin(self, request: Request) -> bool:
        origin = request.headers.get("Origin")
        host = request.headers.get("Host")
        if not origin or not host:
            return False
        o = urlsplit(origin)
        return o.scheme in ("http", "https") and o.netloc.lower() == host.lower()

    def _check(self, _connection: ServerConnection, request: Request) -> Response | None:
        """websockets' process_request: answer HTTP here; let an allowed upgrade through."""
        if request.headers.get("Upgrade", "").lower() == "websocket":
            if not self._authorised(request):
                return _html(http.HTTPStatus.UNAUTHORIZED, "no access token")
            if not self._same_origin(request):
                return _html(http.HTTPStatus.FORBIDDEN, "foreign origin")
            return None
        url = urlsplit(request.path)
        query = parse_qs(url.query)
        given = query.get("token", [None])[0]
        operator = query.get("operator", [None])[0]
        # a login link: the token (or, with --no-token, just an operator name)
        if given is not None or (self.token is None and operator is not None):
            if self.token is not None and not _same(given, self.token):
                return _html(http.HTTPStatus.FORBIDDEN,
                             _REFUSED_PAGE.format(reason="That link's token is not this "
                                                         "server's (it may have restarted)."))
            bad = operator_problem(operator)
            if bad:
                return _html(http.HTTPStatus.BAD_REQUEST, _REFUSED_PAGE.format(reason=bad))
            cookie = (f"{self.cookie_name}={self.token or ''}; Path=/; HttpOnly; "
                      "SameSite=Strict")
            headers = [("Location", url.path or "/"), ("Set-Cookie", cookie)]
            if operator:
                headers.append(("Set-Cookie", f"{self.operator_cookie}="
                                f"{quote(operator.strip())}; Path=/; SameSite=Strict; Max-Age=300"))
            return _html(http.HTTPStatus.SEE_OTHER, "", headers)
        if not self._authorised(request):
            return _html(http.HTTPStatus.UNAUTHORIZED, _REFUSED_PAGE.format(
                reason="This browser has not presented the server's access token."))
        return self._static(url.path, "gzip" in request.headers.get("Accept-Encoding", ""))

    def _static(self, path: str, use_gzip: bool) -> Response:
        """The viser client (one self-contained index.html, our script added) and our script."""
        if path in ("", "/", "/index.html"):
            key = "index"
        elif path == SCRIPT_PATH:
            key = "script"
        else:
            return _html(http.HTTPStatus.NOT_FOUND, "not found")
        if key not in self._files:
            if key == "index":
                page = (_CLIENT_BUILD / "index.html").read_bytes()
                tag = f'<script src="{SCRIPT_PATH}"></script></head>'.encode()
                data, mime = page.replace(b"</head>", tag, 1), "text/html; charset=utf-8"
            else:
                data, mime = _SCRIPT_FILE.read_bytes(), "application/javascript"
            self._files[key] = (data, gzip.compress(data), mime)
        plain, packed, mime = self._files[key]
        body = packed if use_gzip else plain
        headers = Headers({"Content-Type": mime, "Content-Length": str(len(body)),
                           "Content-Encoding": "gzip" if use_gzip else "identity",
                           "Cache-Control": "no-store"})
        return Response(200, "OK", headers, body)

    # ---- relaying -------------------------------------------------------------------------
    async def _relay(self, client: ServerConnection) -> None:
        protocols = [client.subprotocol] if client.subprotocol else None
        try:
            upstream = await connect(
                f"ws://127.0.0.1:{self.upstream_port}", subprotocols=protocols,
                additional_headers={GATEWAY_HEADER: self.gateway_secret},
                max_size=MAX_MESSAGE, compression=None, proxy=None, ping_interval=None,
            )
        except (OSError, ConnectionClosed) as e:
            log.warning("UI gateway: viser did not accept the relay: %s", e)
            await client.close(1011, "UI server unavailable")
            return

        async def pump(src: Any, dst: Any) -> None:
            with contextlib.suppress(ConnectionClosed):
                async for message in src:
                    await dst.send(message)

        async with upstream:
            tasks = [asyncio.create_task(pump(client, upstream)),
                     asyncio.create_task(pump(upstream, client))]
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        await client.close()


class _Refused(Exception):
    """A direct connection to viser's internal port, without the gateway secret."""


class _QuietRefusals(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not isinstance(exc, _Refused)


def guard_viser(server: viser.ViserServer, gateway_secret: str) -> None:
    """Make viser close, before sending anything, every connection that lacks the gateway
    secret. viser 1.1 has no auth hook; its transport runs its connect callbacks in order
    before it starts sending, with the raw connection already registered, so ours goes first.
    Clients that connected before the guard was in place (the few milliseconds after viser
    started, before any page existed) are disconnected."""
    infra = server._websock_server  # noqa: SLF001 - viser 1.1 (pinned <1.2) has no public hook

    async def guard(conn: Any) -> None:
        raw = infra._live_connections.get(conn.client_id)  # noqa: SLF001
        if raw is not None and _same(raw.request.headers.get(GATEWAY_HEADER), gateway_secret):
            return
        infra._client_state_from_id.pop(conn.client_id, None)  # noqa: SLF001
        infra._live_connections.pop(conn.client_id, None)  # noqa: SLF001
        if raw is not None:
            await raw.close(4403, "connect through the hazardnav gateway")
        raise _Refused()

    logging.getLogger("websockets.server").addFilter(_QuietRefusals())
    infra._client_connect_cb.insert(0, guard)  # noqa: SLF001
    infra.disconnect_all_clients()
