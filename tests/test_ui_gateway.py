"""Nobody drives the UI without the server's token: real websocket clients and a real browser
against a real server.

A forged websocket client (any Origin, no token) used to connect and press buttons. Now a
connection without the token's cookie, or from a foreign Origin, is refused in the handshake
(before any data), a local process that finds viser's internal port is closed before any data
too, and the printed link (with the token) is the only way in.
"""

from __future__ import annotations

import http.cookiejar
import urllib.error
import urllib.request

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.browser import RunningUI, open_browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_gateway") / "ui.db"
    Store.open(db).close()
    r = RunningUI(db, live=False, ask_name=False, token="s3cret-token-for-tests")
    yield r
    r.stop()


def _cookie(ui) -> str:
    return f"{ui.ui.gateway.cookie_name}={ui.ui.token}"


def _ws(ui, port: int | None = None, **headers):
    port = port or ui.ui.port
    return connect(f"ws://127.0.0.1:{port}", subprotocols=["viser-v" + _viser_version()],
                   additional_headers=headers, open_timeout=10, proxy=None)


def _viser_version() -> str:
    import viser

    return viser.__version__


def _jobs(ui) -> int:
    return len(ui.ui.state.store.jobs.find())


def test_a_websocket_without_the_token_is_refused_before_any_data(ui):
    before = (_jobs(ui), len(ui.ui.state.clients))
    for headers in ({}, {"Origin": f"http://127.0.0.1:{ui.ui.port}"},
                    {"Origin": "http://evil.example", "Cookie": "hazardnav_token_1=guess"},
                    {"Cookie": f"{ui.ui.gateway.cookie_name}=wrong-token",
                     "Origin": f"http://127.0.0.1:{ui.ui.port}"}):
        with pytest.raises(InvalidStatus) as refused:
            _ws(ui, **headers)
        assert refused.value.response.status_code == 401, headers
    assert (_jobs(ui), len(ui.ui.state.clients)) == before


def test_a_websocket_with_the_token_from_a_foreign_origin_is_refused(ui):
    """Cross-site websocket hijacking: a page elsewhere rides on the operator's cookie."""
    before = len(ui.ui.state.clients)
    for origin in ("http://evil.example", f"http://127.0.0.1:{ui.ui.port + 1}", None):
        headers = {"Cookie": _cookie(ui)}
        if origin:
            headers["Origin"] = origin
        with pytest.raises(InvalidStatus) as refused:
            _ws(ui, **headers)
        assert refused.value.response.status_code == 403, origin
    assert len(ui.ui.state.clients) == before


def test_with_the_token_and_its_own_origin_the_ui_answers(ui):
    with _ws(ui, Cookie=_cookie(ui), Origin=f"http://127.0.0.1:{ui.ui.port}") as ws:
        first = ws.recv(timeout=20)
        assert isinstance(first, bytes) and len(first) > 0  # viser's messages (msgpack)


def test_viser_internal_port_refuses_a_direct_connection(ui):
    """A local process that finds viser's internal port gets closed before any data."""
    internal = ui.ui.server.get_port()
    assert internal != ui.ui.port
    before = len(ui.ui.state.clients)
    ws = _ws(ui, port=internal)
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4403
    ws.close()
    assert len(ui.ui.state.clients) == before


def test_http_needs_the_link_then_the_cookie(ui):
    base = ui.ui.base_url
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(base + "/", timeout=10)
    assert e.value.code == 401 and b"token" in e.value.read()
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(base + "/?token=not-it", timeout=10)
    assert e.value.code == 403

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.build_opener(NoRedirect).open(ui.url, timeout=10)
    assert e.value.code == 303 and e.value.headers["Location"] == "/"
    cookie = e.value.headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and ui.ui.token in cookie
    jar = http.cookiejar.CookieJar()
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
    with opener.open(ui.url, timeout=20) as r:
        page = r.read()
    assert r.status == 200 and b"/hazardnav/ui.js" in page  # viser's page, our script added
    with opener.open(base + "/hazardnav/ui.js", timeout=10) as r:
        assert b"Enter" in r.read()


def test_no_token_is_refused_off_loopback(tmp_path):
    from app.ui.server import HazardnavUI, UiOptions
    from labeling.errors import HazardnavError
    from labeling.store import Store

    db = tmp_path / "x.db"
    Store.open(db).close()
    with pytest.raises(HazardnavError, match="only allowed on 127.0.0.1"):
        HazardnavUI(db, UiOptions(host="0.0.0.0", no_token=True, live=False))


@pytest.mark.browser
def test_the_browser_sees_a_refusal_without_the_link_and_the_ui_with_it(ui, tmp_path_factory):
    gen = open_browser(tmp_path_factory)
    browser = next(gen)
    try:
        page = browser.new_isolated_page(ui.ui.base_url + "/")
        assert "needs its access link" in page.content()
        assert page.get_by_role("tab", name="Annotate").count() == 0
        page.goto(ui.url)
        page.get_by_role("tab", name="Annotate").wait_for(timeout=60_000)
        assert "token=" not in page.url  # the token left the address bar
    finally:
        gen.close()
