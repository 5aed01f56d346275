"""Bus message decoding under attack (issue 12, part 4): for every method of every served
driver (arm, camera, base, and the control methods), random payloads -- random bytes, random
JSON values, mutations of valid requests, NaN / Infinity / 1e400 text, integers of thousands of
digits, deep nesting, truncations -- get a well-formed error reply, never an exception and never
a motion: the simulated arm's TRUE joints and the base's TRUE pose stay where they were and no
motion or navigation is started.

The requests go straight to the server's dispatcher (``DriverServer.dispatch``: the code path
of a query, without zenoh) for speed; one slower test sends them over a real loopback session.

Accepted replies (anything else fails the test):

- ``BAD_REQUEST``: the payload is malformed -- the expected answer to almost every case;
- ``NOT_IN_CONTROL``: a well-formed request to a claimed method (a motion, freedrive, recording)
  without the claim, or a claim/release by another runner than the claimant;
- ``OUT_OF_BOUNDS``: a well-formed motion request beyond the bus's bounds (e.g. t_s = 1e308 s);
- the driver's own refusal of a well-formed request that names nothing it knows:
  ``EXECUTION_FAULT`` (arm/motion_status of an unknown id), ``NAV_FAILED`` (base status or
  cancel of an unknown id), ``NOT_SUPPORTED`` (ik, linear moves, freedrive, recording: the
  simulated arm lacks them);
- success only for methods that cannot move anything (state, pose, status, capture, stops,
  a release when nothing is claimed).

Never accepted: ``DRIVER_ERROR`` (an exception inside the server), a reply that is not a
protocol reply, an exception out of the dispatcher, or any change of the TRUE state. With the
claim held (``test_claimed_methods_with_the_claim``) only ``BAD_REQUEST`` is accepted: there the
payloads are mutations that are invalid by construction (a required field missing, of a wrong
JSON type, non-finite, the text cut short, the schema version wrong).
"""

from __future__ import annotations

import json
import secrets
import string
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.bus import messages as protocol
from drivers.bus import session as bus
from drivers.bus.serve import DriverServer, Served, serve_drivers
from drivers.bus.session import BusConfig, RunnerPresence, open_loopback_pair, open_session
from drivers.interfaces import DriverError
from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.config import load_world_config
from drivers.sim.world import SimWorld
from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.reasons import ErrorCode
from tests.fakes.bus_fakes import FakeCamera

pytestmark = pytest.mark.fuzz

FREE, HELD = "fz-free", "fz-held"

#: codes any fuzzed request may get (see the module doc)
ACCEPTED = frozenset({ErrorCode.BAD_REQUEST, ErrorCode.NOT_IN_CONTROL, ErrorCode.OUT_OF_BOUNDS,
                      ErrorCode.EXECUTION_FAULT, ErrorCode.NAV_FAILED, ErrorCode.NOT_SUPPORTED})
#: methods whose success reply moves nothing (after the robot id: driver/method)
HARMLESS_OK = frozenset({"arm/state", "arm/motion_status", "arm/stop", "camera/capture", "base/navigation_status",
                         "base/cancel", "base/pose", "base/stop", "arm/release", "base/release", "stop"})

# ------------------------------------------------------------------- valid requests

_Q0 = [0.0, -1.9, 2.2, -1.87, -1.5708, 0.0]
_T_TCP = T_from_xyzrpy([0.4, 0.1, 0.3, 180.0, 0.0, 0.0]).tolist()

#: one valid request (fields without ``v`` and ``claim``) per method
VALID: dict[str, dict[str, Any]] = {
    "state": {}, "stop": {}, "stop_recording": {}, "capture": {}, "pose": {},
    "move_joints": {"q_waypoints": [_Q0, [q + 0.05 for q in _Q0]], "t_s": [0.0, 1.0]},
    "motion_status": {"motion_id": "m1"},
    "ik": {"T_base_tcp": _T_TCP, "q_seed": _Q0},
    "move_linear": {"T_base_tcp_waypoints": [_T_TCP], "speed": 0.1, "acc": 0.5, "blend": 0.0},
    "set_freedrive": {"on": True},
    "start_recording": {"rate_hz": 50.0},
    "claim": {"session": "feedc0de", "claim_id": "c1"},
    "release": {"claim_id": "c1"},
    "navigate": {"T_map_mobile": T_from_xyzrpy([0.5, 0.2, 0.0, 0.0, 0.0, 10.0]).tolist()},
    "navigation_status": {"nav_id": "n1"},
    "cancel": {"nav_id": "n1"},
}

#: the JSON type of every request field (for mutations of a wrong type)
FIELD_KIND = {"q_waypoints": "array", "t_s": "array", "T_base_tcp": "array", "q_seed": "array",
              "T_base_tcp_waypoints": "array", "T_map_mobile": "array", "speed": "number", "acc": "number",
              "blend": "number", "rate_hz": "number", "on": "bool", "motion_id": "string", "nav_id": "string",
              "session": "string", "claim_id": "string"}
#: fields without which a request is invalid
REQUIRED = {m: set(f) - {"rate_hz"} for m, f in VALID.items()}


def method_of(key_expr: str) -> str:
    return key_expr.split("/")[-1]


# ------------------------------------------------------------------------ strategies

_scalars = (st.none() | st.booleans() | st.integers(-(2 ** 70), 2 ** 70)
            | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20))
json_values = st.recursive(_scalars, lambda c: st.lists(c, max_size=6) | st.dictionaries(st.text(max_size=10), c, max_size=6),
                           max_leaves=40)
_text_keys = st.sampled_from(sorted(FIELD_KIND)) | st.text(max_size=10)
#: values of a JSON type that a field of ``kind`` never accepts
_WRONG = {
    "array": st.none() | st.booleans() | st.text(max_size=10) | st.dictionaries(st.text(max_size=5), _scalars, max_size=3)
    | st.floats(allow_nan=False) | st.integers(),
    "number": st.none() | st.booleans() | st.text(max_size=10) | st.lists(_scalars, max_size=3)
    | st.dictionaries(st.text(max_size=5), _scalars, max_size=3),
    "optional_number": st.booleans() | st.text(max_size=10) | st.lists(_scalars, max_size=3)  # null is valid there
    | st.dictionaries(st.text(max_size=5), _scalars, max_size=3),
    "bool": st.none() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=10) | st.lists(_scalars, max_size=3),
    "string": st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.just("")
    | st.lists(_scalars, max_size=3),
}
_NON_FINITE = st.sampled_from(["NaN", "-NaN", "Infinity", "-Infinity", "1e400", "-1e999", "1" + "0" * 5000])


def _dump(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _with_v(fields: dict[str, Any], claim: str | None) -> dict[str, Any]:
    return {"v": 1, **fields, **({"claim": claim} if claim is not None else {})}


def _replace_first_number(text: str, token: str) -> str | None:
    """``text`` with its first JSON number replaced by ``token`` (None without a number)."""
    for i, ch in enumerate(text):
        if ch in "-0123456789" and (i == 0 or text[i - 1] in ":[,"):
            j = i + 1
            while j < len(text) and text[j] in "0123456789.eE+-":
                j += 1
            return text[:i] + token + text[j:]
    return None


def _deep(depth: int, leaf: str = "0") -> str:
    return "[" * depth + leaf + "]" * depth


@st.composite
def broken_requests(draw, method: str, claim: str | None) -> bytes:
    """A request to ``method`` that is invalid by construction (module doc)."""
    valid = _with_v(VALID[method], claim)
    kinds = ["truncate", "bad_v", "not_object", "bad_utf8"]
    if REQUIRED[method]:
        kinds += ["drop", "wrong_type", "deep"]
    if any(FIELD_KIND[f] in ("array", "number") for f in REQUIRED[method]):
        kinds.append("non_finite")
    if "rate_hz" in VALID[method]:
        kinds.append("wrong_type_optional")
    kind = draw(st.sampled_from(kinds))
    if kind == "truncate":
        text = _dump(valid)
        return text[:draw(st.integers(0, len(text) - 1))]
    if kind == "bad_v":
        v = draw(json_values.filter(lambda x: type(x) is not int or x != 1))
        return _dump({**valid, "v": v})
    if kind == "not_object":
        return _dump(draw(st.lists(json_values, max_size=4) | _scalars))
    if kind == "bad_utf8":
        text = _dump(valid)
        i = draw(st.integers(0, len(text)))
        return text[:i] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x80\x80"])) + text[i:]
    fields = sorted(REQUIRED[method])
    if kind == "drop":
        gone = draw(st.sets(st.sampled_from(fields), min_size=1))
        return _dump({k: v for k, v in valid.items() if k not in gone})
    if kind == "wrong_type":
        f = draw(st.sampled_from(fields))
        return _dump({**valid, f: draw(_WRONG[FIELD_KIND[f]])})
    if kind == "wrong_type_optional":
        return _dump({**valid, "rate_hz": draw(_WRONG["optional_number"])})
    if kind == "deep":
        f = draw(st.sampled_from(fields))
        depth = draw(st.integers(8, 3000) | st.just(100_000))
        text = _dump({**valid, f: None}).decode().replace(f'"{f}":null', f'"{f}":{_deep(depth)}')
        return text.encode()
    # non_finite: the first number of a required numeric field
    f = draw(st.sampled_from([f for f in fields if FIELD_KIND[f] in ("array", "number")]))
    field_text = _dump(valid[f]).decode()
    bad = _replace_first_number(field_text, draw(_NON_FINITE))
    assert bad is not None
    return _dump({**valid, f: None}).decode().replace(f'"{f}":null', f'"{f}":{bad}').encode()


@st.composite
def any_requests(draw, method: str, claim: str | None = None) -> bytes:
    """Anything at all, and mutations of the valid request that may stay valid."""
    kind = draw(st.sampled_from(["bytes", "json", "object", "mutate", "broken", "huge", "unicode"]))
    if kind == "bytes":
        return draw(st.binary(max_size=512))
    if kind == "json":
        return _dump(draw(json_values))
    if kind == "object":
        return _dump({"v": 1, **draw(st.dictionaries(_text_keys, json_values, max_size=6))})
    if kind == "mutate":       # any value for any field (it may happen to be valid)
        fields = dict(_with_v(VALID[method], claim))
        for k in draw(st.lists(_text_keys, max_size=3)):
            fields[k] = draw(json_values)
        return _dump(fields)
    if kind == "huge":
        valid = _dump(_with_v(VALID[method], claim)).decode()
        token = draw(st.sampled_from(["1e308", "-1e308", "1e-320", "9" * 400, "-" + "9" * 30, "0.0" + "0" * 300 + "1"]))
        return (_replace_first_number(valid, token) or valid).encode()
    if kind == "unicode":
        return _dump({"v": 1, draw(st.text(alphabet=string.printable + "\u0000\u202e\ud7ff\uffff", max_size=8)):
                      draw(st.text(max_size=30))})
    return draw(broken_requests(method, claim))


# --------------------------------------------------------------------------- the rigs

@dataclass
class Rig:
    world: SimWorld
    servers: list[DriverServer]
    claim_id: str | None = None
    presence: RunnerPresence | None = None

    def keys(self) -> list[str]:
        return [k for s in self.servers for k in s.keys]

    def dispatch(self, key_expr: str, payload: bytes) -> Served:
        for s in self.servers:
            if key_expr in s.keys:
                return s.dispatch(key_expr, payload)
        raise KeyError(key_expr)

    def truth(self) -> tuple[np.ndarray, np.ndarray, int, int]:
        t = self.world.truth(include_motions=False)
        return self.world.q_true(), self.world.T_map_mobile(), len(t["motion_starts_wall"]), len(t["nav_starts_wall"])


def _make_rig(session, robot: str) -> Iterator[Rig]:
    world = SimWorld(load_world_config(None, seed=0, robot_id=robot))
    with serve_drivers(session, robot, arm=SimArm(world), base=SimBase(world)) as moving, \
            serve_drivers(session, robot, camera=FakeCamera(width=64, height=48)) as camera:
        yield Rig(world, [moving, camera])


@pytest.fixture(scope="module")
def free_rig() -> Iterator[Rig]:
    """Arm, base and camera of a robot that nobody has claimed (an isolated session: no network)."""
    with open_session(BusConfig()) as session:
        yield from _make_rig(session, FREE)


@pytest.fixture(scope="module")
def held_rig() -> Iterator[Rig]:
    """The same, claimed by a runner (its token on the same session): its claim id is the rig's."""
    with open_session(BusConfig()) as session:
        for rig in _make_rig(session, HELD):
            rig.presence = RunnerPresence(session, HELD)
            rig.claim_id = secrets.token_hex(8)
            for driver in ("arm", "base"):
                served = rig.dispatch(protocol.key(HELD, driver, "claim"),
                                      _dump({"v": 1, "session": rig.presence.session_id, "claim_id": rig.claim_id}))
                assert served.ok, served.data
            yield rig
            rig.presence.close()


def check_reply(key_expr: str, served: Served, accepted: frozenset[str] = ACCEPTED) -> None:
    """A protocol reply with an accepted code; a success only where nothing can move."""
    assert isinstance(served, Served)
    short = key_expr.split("/", 2)[2]
    if served.ok:
        assert short in HARMLESS_OK, f"{key_expr} obeyed a fuzzed request"
        if not served.binary:
            protocol.decode_reply(served.data)
        return
    with pytest.raises(DriverError) as e:
        protocol.decode_reply(served.data)
    assert e.value.code == served.code
    assert served.code in accepted, f"{key_expr}: {served.code}: {e.value.message}"


def _keys(rig_robot: str, drivers: tuple[str, ...], skip: frozenset[str] = frozenset()) -> list[str]:
    keys = [protocol.key(rig_robot, d, m) for d in drivers for m in protocol.METHODS[d] if m not in skip]
    return keys + ([protocol.robot_stop_key(rig_robot)] if "arm" in drivers else [])


@st.composite
def keyed_requests(draw, keys: list[str]) -> tuple[str, bytes]:
    key_expr = draw(st.sampled_from(keys))
    method = method_of(key_expr)
    return key_expr, draw(any_requests(method if method in VALID else "stop"))


def _fuzz_free(rig: Rig, key_expr: str, payload: bytes) -> None:
    before = rig.truth()
    served = rig.dispatch(key_expr, payload)
    check_reply(key_expr, served)
    after = rig.truth()
    assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1]) and after[2:] == before[2:]


# ------------------------------------------------------------------------------ tests

# claim is fuzzed on the held rig: on a free one a well-formed claim waits 1 s for its token
ARM_KEYS = _keys(FREE, ("arm",), skip=frozenset({"claim"}))
BASE_KEYS = _keys(FREE, ("base",), skip=frozenset({"claim"}))
CAMERA_KEYS = _keys(FREE, ("camera",))


@given(keyed_requests(ARM_KEYS))
def test_arm_methods(free_rig, case):
    _fuzz_free(free_rig, *case)


@given(keyed_requests(BASE_KEYS))
def test_base_methods(free_rig, case):
    _fuzz_free(free_rig, *case)


@given(keyed_requests(CAMERA_KEYS))
def test_camera_methods(free_rig, case):
    _fuzz_free(free_rig, *case)


HELD_CLAIMED = [protocol.key(HELD, d, m) for d in ("arm", "base") for m in sorted(protocol.CLAIMED_METHODS[d])]


@st.composite
def held_cases(draw) -> tuple[str, bytes]:
    key_expr = draw(st.sampled_from(HELD_CLAIMED))
    return key_expr, draw(broken_requests(method_of(key_expr), draw(st.sampled_from(["<claim>", None]))))


@given(held_cases())
def test_claimed_methods_with_the_claim(held_rig, case):
    """Broken motion requests carrying the claimant's own claim id: BAD_REQUEST, nothing moves."""
    key_expr, payload = case
    payload = payload.replace(b'"<claim>"', _dump(held_rig.claim_id))
    before = held_rig.truth()
    served = held_rig.dispatch(key_expr, payload)
    check_reply(key_expr, served, accepted=frozenset({ErrorCode.BAD_REQUEST}))
    after = held_rig.truth()
    assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1]) and after[2:] == before[2:]


HELD_CONTROL = [protocol.key(HELD, d, m) for d in ("arm", "base") for m in ("claim", "release")]


@given(keyed_requests(HELD_CONTROL))
def test_claim_and_release_by_strangers(held_rig, case):
    """Claims and releases by anyone but the claimant: refused, and the claim stays where it was."""
    key_expr, payload = case
    served = held_rig.dispatch(key_expr, payload)
    check_reply(key_expr, served, accepted=frozenset({ErrorCode.BAD_REQUEST, ErrorCode.NOT_IN_CONTROL}))
    for s in held_rig.servers:
        if s.gate is not None:
            assert s.gate.claimant is not None and s.gate.claimant.claim_id == held_rig.claim_id


def test_a_claim_with_a_session_id_that_is_no_key_chunk_is_a_bad_request(free_rig):
    for session_id in ["a/b", "", "*", "x y", "é"]:
        served = free_rig.dispatch(protocol.key(FREE, "arm", "claim"),
                                   _dump({"v": 1, "session": session_id, "claim_id": "c1"}))
        assert served.code == ErrorCode.BAD_REQUEST, served.data


# over a real loopback session: fewer cases (each one is a zenoh round trip)
ZENOH = "fz-zenoh"
ZENOH_KEYS = _keys(ZENOH, ("arm", "base", "camera"), skip=frozenset({"claim"}))


@pytest.fixture(scope="module")
def over_zenoh() -> Iterator[tuple[Rig, Any]]:
    """The free rig's drivers served on a loopback session, and a client session connected to it."""
    with open_loopback_pair() as (server, client):
        for rig in _make_rig(server, ZENOH):
            with bus.LivelinessWatcher(client, protocol.alive_pattern(ZENOH, "camera")) as w:   # served last
                assert w.wait_alive(10.0)
            yield rig, client


@settings(max_examples=max(10, settings().max_examples // 5))
@given(keyed_requests(ZENOH_KEYS))
def test_over_a_real_session(over_zenoh, case):
    key_expr, payload = case
    rig, client = over_zenoh
    before = rig.truth()
    try:
        reply = bus.query(client, key_expr, payload, timeout_s=5.0)
    except DriverError as exc:
        assert exc.code in ACCEPTED, f"{key_expr}: {exc}"
    else:
        assert key_expr.split("/", 2)[2] in HARMLESS_OK, f"{key_expr} obeyed a fuzzed request"
        if not key_expr.endswith("/capture"):
            protocol.decode_reply(reply)
    after = rig.truth()
    assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1]) and after[2:] == before[2:]
