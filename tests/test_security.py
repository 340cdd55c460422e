"""A web page elsewhere cannot drive the robot through the user's browser (same-origin on every
bind, loopback included), and a request refused changes nothing. Beyond loopback the server has
one listening socket, and every route but health and every WebSocket (viser's included) needs
the one token."""

from __future__ import annotations

import asyncio
import ipaddress
import os
from pathlib import Path

import httpx
import pytest
import viser
import websockets
from support import start_server, stop


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    proc, base = start_server(tmp_path_factory.mktemp("data"))
    yield base
    stop(proc)


def _estop(base: str) -> bool:
    return httpx.get(base + "/api/state", timeout=5).json()["estop"]


def test_a_cross_origin_post_is_refused_and_changes_nothing(live):
    assert not _estop(live)
    r = httpx.post(live + "/api/estop", headers={"Origin": "http://evil.example"}, timeout=5)
    assert r.status_code == 403 and "cross-origin" in r.json()["detail"]
    assert not _estop(live)
    same = live  # the page's own origin is the server's
    assert httpx.post(live + "/api/estop", headers={"Origin": same}, timeout=5).status_code == 200
    assert httpx.post(live + "/api/estop/release", headers={"Origin": same}, timeout=5).status_code == 200


def test_a_form_or_text_body_is_refused_before_anything_reads_it(live):
    httpx.post(live + "/api/estop", timeout=5).raise_for_status()
    try:
        for kind, body in (("application/x-www-form-urlencoded", "a=b"), ("text/plain", "{}")):
            r = httpx.post(live + "/api/estop/release", content=body, headers={"content-type": kind}, timeout=5)
            assert r.status_code == 415, (kind, r.text)
            assert _estop(live), kind  # still engaged: nothing happened
        r = httpx.patch(live + "/api/gains", content='{"sagittal.hip": {"kp": 1}}',
                        headers={"content-type": "text/plain"}, timeout=5)
        assert r.status_code == 415
    finally:
        httpx.post(live + "/api/estop/release", timeout=5).raise_for_status()


def test_a_cross_origin_websocket_is_closed_and_a_same_origin_one_streams(live):
    port = live.rsplit(":", 1)[1]

    async def first(origin: str) -> str | int:
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry", origin=origin) as ws:
            try:
                return await asyncio.wait_for(ws.recv(), timeout=10)
            except websockets.exceptions.ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else -1

    assert asyncio.run(first("http://evil.example")) == 4403
    assert '"tick"' in asyncio.run(first(f"http://127.0.0.1:{port}"))


# -- beyond loopback: one port, one token -----------------------------------------------------------

TOKEN = "pushlab-test-token-0123456789"


def _listening(pid: int) -> list[tuple[str, int]]:
    """The process's listening TCP sockets as (address, port), from /proc."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state != "0A" or inode not in inodes:  # 0A: LISTEN
                continue
            addr_hex, port_hex = local.split(":")
            raw = bytes.fromhex(addr_hex)
            # /proc prints each 32-bit word in host (little-endian) order
            words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            addr = ipaddress.ip_address(words) if width == 8 else ipaddress.IPv6Address(words)
            out.append((str(addr), int(port_hex, 16)))
    return out


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    """``pushlab serve --host 0.0.0.0 --token-file F`` with the dashboard, probed on 127.0.0.1."""
    data = tmp_path_factory.mktemp("remote")
    token_file = data / "token"
    token_file.write_text(TOKEN + "\n")
    proc, base = start_server(data, "--host", "0.0.0.0", "--token-file", str(token_file), ui=True)
    yield proc, base
    stop(proc)


def _get_paths(base: str) -> list[str]:
    """Every GET route of the app, path parameters filled in, and the pages."""
    spec = httpx.get(base + "/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10).json()
    paths = []
    for path, ops in spec["paths"].items():
        if "get" in ops and path != "/api/health":
            paths.append(path.replace("{name}", "x.csv").replace("{trial_id}", "1").replace("{", "").replace("}", ""))
    return sorted(set(paths)) + ["/", "/docs", "/openapi.json", "/viser/", "/static/app.js", "/redoc"]


def test_beyond_loopback_the_server_has_one_listening_socket(remote):
    """One non-loopback listening socket: the API's port. viser's own server listens on
    127.0.0.1 only, and answers nothing that does not come through the relay."""
    proc, base = remote
    port = int(base.rsplit(":", 1)[1])
    sockets = _listening(proc.pid)
    outside = [(a, p) for a, p in sockets if not a.startswith("127.") and a != "::1"]
    assert outside == [("0.0.0.0", port)], sockets
    internal = [p for a, p in sockets if a.startswith("127.")]
    assert internal, "the dashboard's viser server should listen on loopback"
    for p in internal:
        assert httpx.get(f"http://127.0.0.1:{p}/", timeout=5).status_code == 403

        async def handshake(p: int = p) -> None:
            async with websockets.connect(f"ws://127.0.0.1:{p}", subprotocols=["viser-v0"]):
                pass

        with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
            asyncio.run(handshake())
        assert refused.value.response.status_code == 403


def test_without_the_token_every_route_but_health_refuses(remote):
    _, base = remote
    paths = _get_paths(base)
    assert len(paths) > 20
    for path in paths:
        r = httpx.get(base + path, timeout=10)
        assert r.status_code == 401, (path, r.status_code)
        r = httpx.get(base + path, headers={"Authorization": "Bearer wrong-token-of-the-same-size"}, timeout=10)
        assert r.status_code == 401, path
    for method, path in (("POST", "/api/estop"), ("POST", "/api/estop/release"), ("PATCH", "/api/gains"),
                         ("POST", "/api/push"), ("PUT", "/api/presets/x"), ("POST", "/api/backend")):
        assert httpx.request(method, base + path, json={}, timeout=10).status_code == 401, path
    assert httpx.get(base + "/api/health", timeout=5).status_code == 200
    assert not httpx.get(base + "/api/health", timeout=5).json().get("token")


def test_without_the_token_every_websocket_closes_4401(remote):
    _, base = remote
    port = base.rsplit(":", 1)[1]

    async def code(path: str, headers: dict | None = None, protocols: list[str] | None = None) -> int | str:
        async with websockets.connect(f"ws://127.0.0.1:{port}{path}", additional_headers=headers,
                                      subprotocols=protocols, max_size=None) as ws:
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=15)
                return "message" if message else "empty"
            except websockets.exceptions.ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else -1

    viser_protocol = [f"viser-v{viser.__version__}"]
    for path, protocols in (("/ws/telemetry", None), ("/viser", viser_protocol)):
        assert asyncio.run(code(path, protocols=protocols)) == 4401, path
        assert asyncio.run(code(path, {"Authorization": "Bearer wrong"}, protocols)) == 4401, path
        # With the token (a script's header, or the browser's cookie) it streams.
        assert asyncio.run(code(path, {"Authorization": f"Bearer {TOKEN}"}, protocols)) == "message", path
        assert asyncio.run(code(path, {"Cookie": f"pushlab_token={TOKEN}"}, protocols)) == "message", path


def test_with_the_token_everything_works_and_a_browser_gives_it_once(remote):
    _, base = remote
    bearer = {"Authorization": f"Bearer {TOKEN}"}
    for path in _get_paths(base):
        r = httpx.get(base + path, headers=bearer, timeout=30)
        assert r.status_code in (200, 404), (path, r.status_code)  # 404: the filled-in name does not exist
    r = httpx.post(base + "/api/estop", headers=bearer, timeout=10)
    assert r.status_code == 200 and httpx.get(base + "/api/state", headers=bearer, timeout=5).json()["estop"]
    assert httpx.post(base + "/api/estop/release", headers=bearer, timeout=10).status_code == 200
    # The browser: /?token= sets the cookie and sends it to the clean URL.
    r = httpx.get(base + "/?token=" + TOKEN, timeout=10)
    assert r.status_code == 303 and r.headers["location"] == "/"
    cookie = r.headers["set-cookie"].lower()
    assert "pushlab_token=" in cookie and "httponly" in cookie and "samesite=strict" in cookie
    with httpx.Client(base_url=base, cookies={"pushlab_token": TOKEN}, timeout=10) as browser:
        assert browser.get("/").status_code == 200 and browser.get("/api/state").status_code == 200
        assert browser.get("/viser/").status_code == 200
    assert httpx.get(base + "/?token=wrong", timeout=10).status_code == 401


def test_a_cross_origin_viser_websocket_is_refused_on_loopback(tmp_path):
    proc, base = start_server(tmp_path, ui=True)
    try:
        port = base.rsplit(":", 1)[1]

        async def first(origin: str) -> str | int:
            async with websockets.connect(f"ws://127.0.0.1:{port}/viser", origin=origin, max_size=None,
                                          subprotocols=[f"viser-v{viser.__version__}"]) as ws:
                try:
                    return "message" if await asyncio.wait_for(ws.recv(), timeout=15) else "empty"
                except websockets.exceptions.ConnectionClosed as exc:
                    return exc.rcvd.code if exc.rcvd else -1

        assert asyncio.run(first("http://evil.example")) == 4403
        assert asyncio.run(first(f"http://127.0.0.1:{port}")) == "message"
    finally:
        stop(proc)
