"""A web page elsewhere cannot drive the robot through the user's browser (same-origin on every
bind, loopback included), and a request refused changes nothing."""

from __future__ import annotations

import asyncio

import httpx
import pytest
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
