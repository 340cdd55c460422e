"""Bad input at the API: schemathesis against a live server's OpenAPI schema, and hypothesis
on the gain and push models. No request may produce a 5xx, change state when it is rejected,
or put a non-finite number into a command."""

from __future__ import annotations

import math
import time

import httpx
import pytest
from support import start_server, stop

schemathesis = pytest.importorskip("schemathesis")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from app.server.api.models import PushIn  # noqa: E402
from controller.errors import GainsError  # noqa: E402
from controller.gains import Gains  # noqa: E402


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    proc, base = start_server(tmp_path_factory.mktemp("fuzz"))
    yield base
    stop(proc)


def _state(base: str) -> dict:
    s = httpx.get(base + "/api/state", timeout=5).json()
    return {"gains": httpx.get(base + "/api/gains", timeout=5).json()["gains"],
            "presets": httpx.get(base + "/api/presets", timeout=5).json(),
            "controller": (s["controller_enabled"], tuple(s["strategies"])), "estop": s["estop"],
            "backend": s["backend"], "trials": len(httpx.get(base + "/api/trials", timeout=5).json())}


def test_schemathesis_against_the_live_server(live):
    """Every operation of the OpenAPI schema, fuzzed (schemathesis' own strategies, driven here
    by hypothesis: its pytest plugin does not run on this pytest)."""
    schema = schemathesis.openapi.from_url(live + "/openapi.json")
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 25
    calls = 0

    def fuzz(operation, examples: int) -> None:
        @given(data=st.data())
        @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(data):
            nonlocal calls
            case = data.draw(operation.as_strategy())
            t_before = time.time()
            before = _state(live)
            response = case.call(base_url=live, timeout=60)
            calls += 1
            assert response.status_code < 500, (case.method, case.path, response.text[:300])
            after = _state(live)
            # The live robot may fall meanwhile from an earlier accepted push (a fall turns the
            # controller off), or its simulation blow up and start over (which turns a controller
            # stopped by a fall back on): the runtime acting, not the rejected request.
            acted = any(e["kind"] in ("fall", "sim_reset") for e in httpx.get(live + "/api/events", timeout=5).json()
                        if e["wall_time"] > t_before - 0.5)
            if (400 <= response.status_code < 500 and case.method.upper() in ("POST", "PUT", "PATCH", "DELETE")
                    and not acted):
                assert after == before, f"a rejected {case.method} {case.path} changed state"
            state = httpx.get(live + "/api/state", timeout=5).json()
            assert all(math.isfinite(v) for v in state["group_output"].values())
            assert state["status"] != "halted", state["error"]

        check()

    for operation in operations:
        slow = operation.path in ("/api/experiments", "/api/recovery-map")  # each call runs push tests
        fuzz(operation, 3 if slow else 12)
    assert calls > 100


@given(kp=st.floats(allow_nan=True, allow_infinity=True), kd=st.floats(allow_nan=True, allow_infinity=True))
@settings(max_examples=300, deadline=None)
def test_gains_accept_exactly_the_finite_values_in_bounds(surena, kp, kd):
    g = Gains.defaults(surena)
    group = surena.group("sagittal.hip")
    ok = all(math.isfinite(v) and v >= 0 for v in (kp, kd)) and kp <= group.kp_max and kd <= group.kd_max
    try:
        new = g.replace({"sagittal.hip": {"kp": kp, "kd": kd}})
    except GainsError:
        assert not ok
    else:
        assert ok and new["sagittal.hip"].kp == kp


@given(impulse=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
       force=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
       duration=st.floats(allow_nan=True, allow_infinity=True),
       direction=st.floats(allow_nan=True, allow_infinity=True))
@settings(max_examples=300, deadline=None)
def test_push_model_yields_only_finite_pushes(impulse, force, duration, direction):
    from pydantic import ValidationError

    try:
        body = PushIn(impulse_Ns=impulse, force_N=force, duration_s=duration, direction_deg=direction)
    except ValidationError:
        return
    request = body.to_request()
    assert math.isfinite(request.force_n) and math.isfinite(request.impulse_ns)
    assert 0.001 <= request.duration <= 5 and math.isfinite(request.direction_deg)
    assert (impulse is None) != (force is None)


_json = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=12),
                     lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4),
                     max_leaves=12)
_plant_keys = st.sampled_from(["servo", "bus", "imu", "joints", "torso", "source", "fit", "identified",
                               "not_identified"])


@given(data=st.dictionaries(_plant_keys, _json, max_size=5))
@settings(max_examples=300, deadline=None)
def test_a_plant_file_is_a_plant_or_a_config_error(surena, data):
    """What ``PUT /api/plant`` and ``--plant FILE`` read: any data is a plant whose every value
    is finite, or a ConfigError that names the key, never another exception."""
    from backends.mujoco_backend import build_model
    from backends.plant import fit_report, plant_from_dict
    from controller.errors import ConfigError

    model = build_model(surena, shared=True)
    try:
        plant = plant_from_dict(data, surena, model)
        fit_report(data)
    except ConfigError as exc:
        assert str(exc).startswith("plant"), exc
        return
    values = [v for s in plant.servo.values() for v in vars(s).values()]
    values += [plant.command_latency_s, *plant.gyro_bias_rad_s, *plant.tilt_bias_rad, *plant.zero_offset_rad.values()]
    assert all(math.isfinite(v) for v in values if v != math.inf)
