"""Interop: MAVSDK (PyPI ``mavsdk`` 4.x, the C library binding, asyncio API) as a ground station.

A real ``python -m sim_vehicle`` process sends to MAVSDK's ``udpin://127.0.0.1:PORT``
(the vehicle's ``--gcs``). MAVSDK must find the autopilot, stream its telemetry with
the values the vehicle was started with, and its Failure plugin must kill motor 2 --
checked where MAVSDK cannot lie: a pymavlink listener on an ``--out`` endpoint reads
ACTUATOR_OUTPUT_STATUS, and the vehicle's truth log records the failure event. With
``SYS_FAILURE_EN=0`` the same inject is refused and nothing fails.

What MAVSDK asks on connect (docs/mavlink.md, "MAVSDK") is answered by the endpoint:
REQUEST_MESSAGE 148 (AUTOPILOT_VERSION), 242 (HOME_POSITION), and the older
REQUEST_AUTOPILOT_CAPABILITIES (520); the first test checks those answers with pymavlink.
"""
from __future__ import annotations

import asyncio
import csv
import math
import threading
import time

import pytest

from t3link import protocol as proto
from t3link.airframe import load_airframe
from pymavlink.dialects.v20 import common as mav

from conftest import free_udp_port, wait_msg
from sim_vehicle.messages import EARTH_RADIUS
from sim_vehicle.truth_log import events_path

try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureResult, FailureType, FailureUnit
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
except ImportError as exc:  # reported by the fixture below: only these tests fail, not the collection
    _MAVSDK_MISSING: ImportError | None = exc
else:
    _MAVSDK_MISSING = None

AF = load_airframe("inverted")
HOVER = [AF.hover_thrust / AF.F_max] * 4 + [0.0] * 4  # override controls: all four motors at hover
ORIGIN = (46.518, 6.566, 400.0)  # --origin: not the default, so the values prove where they came from
CONNECT_TIMEOUT = 20.0  # s, first_autopilot (the vehicle process starts and warms its numba kernels)


@pytest.fixture
def mavsdk_available():
    assert _MAVSDK_MISSING is None, f"mavsdk not importable ({_MAVSDK_MISSING}): install the test extras"


def _run(coro, timeout: float):
    """Run one MAVSDK scenario; a hang becomes a clear TimeoutError instead of a stuck test."""
    return asyncio.run(asyncio.wait_for(coro, timeout))


class _Ground:
    """A MAVSDK ground station on ``udpin://127.0.0.1:port`` (async context manager)."""

    def __init__(self, port: int):
        self.port = port
        self.sdk = None
        self.system = None

    async def __aenter__(self):
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self.sdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        self.system = await self.sdk.first_autopilot(timeout_s=CONNECT_TIMEOUT)
        assert self.system is not None, "MAVSDK found no autopilot"
        return self

    async def __aexit__(self, *exc):
        self.sdk.destroy()


async def _first(gen, cond=lambda x: True, timeout: float = 5.0):
    """First item of a MAVSDK subscription for which ``cond`` holds (TimeoutError otherwise)."""
    async def take():
        async for x in gen:
            if cond(x):
                return x
    return await asyncio.wait_for(take(), timeout)


async def _poll(fn, cond, timeout: float = 5.0, period: float = 0.1):
    """Call the async poll ``fn`` until ``cond(value)``; the last value (check it)."""
    deadline = time.monotonic() + timeout
    while True:
        v = await fn()
        if cond(v) or time.monotonic() > deadline:
            return v
        await asyncio.sleep(period)


class _OverrideStream(threading.Thread):
    """The companion's side: SET_ACTUATOR_CONTROL_TARGET at 250 Hz until stopped (keeps the
    airborne vehicle's motors at hover; without it the override timeout zeroes them all)."""

    def __init__(self, conn, controls, rate: float = 250.0):
        super().__init__(daemon=True)
        self.conn, self.controls, self.period = conn, controls, 1.0 / rate
        self.halt = threading.Event()

    def run(self):
        while not self.halt.wait(self.period):
            self.conn.mav.set_actuator_control_target_send(0, 0, 1, 1, self.controls)


def _drain(conn):
    while conn.recv_match(blocking=False) is not None:
        pass


def _events(truth_csv) -> list[dict]:
    with open(events_path(truth_csv), newline="") as f:
        return list(csv.DictReader(f))


def _command(conn, command, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    for confirmation in range(3):
        _drain(conn)
        conn.mav.command_long_send(1, 1, command, confirmation, *p)
        ack = wait_msg(conn, "COMMAND_ACK", lambda m: m.command == command, timeout / 3)
        if ack is not None:
            return ack.result
    return None


@pytest.mark.timeout(30)
def test_answers_mavsdk_asks_on_connect(mav_client, sim_vehicle):
    """pymavlink: HOME_POSITION is the ground point under the start; 520 gives AUTOPILOT_VERSION."""
    gcs_port = free_udp_port()
    gcs = mav_client(gcs_port)
    veh = sim_vehicle("--start", "2,-3,0", "--yaw", "90", "--origin", ",".join(map(str, ORIGIN)),
                      gcs=gcs_port)
    assert wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout=20) is not None, veh.output()
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 242) == mav.MAV_RESULT_ACCEPTED
    home = wait_msg(gcs, "HOME_POSITION", timeout=3)
    assert home is not None
    lat = ORIGIN[0] + math.degrees(2.0 / EARTH_RADIUS)
    lon = ORIGIN[1] + math.degrees(-3.0 / (EARTH_RADIUS * math.cos(math.radians(ORIGIN[0]))))
    assert home.latitude == round(lat * 1e7) and home.longitude == round(lon * 1e7)
    assert home.altitude == 400_000  # mm AMSL: the ground (z = 0) is the origin's altitude
    assert (home.x, home.y, home.z) == (2.0, -3.0, 0.0)
    assert home.q == pytest.approx([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], abs=1e-6)  # yaw 90°
    # the same point as GLOBAL_POSITION_INT reports for the vehicle standing there
    gpi = wait_msg(gcs, "GLOBAL_POSITION_INT", timeout=3)
    assert abs(gpi.lat - home.latitude) < 20 and abs(gpi.lon - home.longitude) < 20  # within 0.2 m (mocap noise)
    assert abs(gpi.alt - gpi.relative_alt - home.altitude) <= 1
    assert _command(gcs, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == mav.MAV_RESULT_ACCEPTED
    av = wait_msg(gcs, "AUTOPILOT_VERSION", timeout=3)
    assert av is not None and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert _command(gcs, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0) == mav.MAV_RESULT_DENIED
    # a message the vehicle cannot produce is still UNSUPPORTED (GPS_RAW_INT: there is no GPS)
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 24) == mav.MAV_RESULT_UNSUPPORTED
    assert veh.alive


@pytest.mark.timeout(60)
def test_mavsdk_connects_and_streams_telemetry(mavsdk_available, sim_vehicle):
    gcs_port = free_udp_port()
    veh = sim_vehicle("--origin", ",".join(map(str, ORIGIN)), gcs=gcs_port)

    async def scenario():
        async with _Ground(gcs_port) as g:
            assert await g.system.get_system_id() == 1
            tel = TelemetryAsync(g.system)
            att = await _first(tel.subscribe_attitude_euler())
            assert abs(att.roll_deg) < 2 and abs(att.pitch_deg) < 2  # standing on the ground
            quat = await _first(tel.subscribe_attitude_quaternion())
            assert math.isclose(quat.w ** 2 + quat.x ** 2 + quat.y ** 2 + quat.z ** 2, 1.0, rel_tol=1e-4)
            pos = await _first(tel.subscribe_position())
            assert pos.latitude_deg == pytest.approx(ORIGIN[0], abs=1e-6)
            assert pos.longitude_deg == pytest.approx(ORIGIN[1], abs=1e-6)
            assert pos.absolute_altitude_m == pytest.approx(ORIGIN[2], abs=0.05)
            assert abs(pos.relative_altitude_m) < 0.05
            assert await _first(tel.subscribe_armed()) is False
            # HOME_POSITION answers MAVSDK's request on connect: its cached home and health
            home = await _poll(tel.home, lambda h: not math.isnan(h.latitude_deg))
            assert home.latitude_deg == pytest.approx(ORIGIN[0], abs=1e-6)
            assert home.absolute_altitude_m == pytest.approx(ORIGIN[2], abs=1e-3)
            health = await _poll(tel.health, lambda h: h.is_home_position_ok)
            assert health.is_home_position_ok and health.is_gyrometer_calibration_ok
            # the Action plugin arms it (COMPONENT_ARM_DISARM); the heartbeat's armed flag follows
            await ActionAsync(g.system).arm()
            assert await _first(tel.subscribe_armed(), lambda a: a) is True
    _run(scenario(), 45)
    assert veh.alive, veh.output()


@pytest.mark.timeout(60)
def test_mavsdk_failure_inject_kills_motor_2(mavsdk_available, mav_client, sim_vehicle, tmp_path):
    gcs_port, comp_port, out_port = free_udp_port(), free_udp_port(), free_udp_port()
    listener = mav_client(out_port)
    comp = mav_client(comp_port, proto.VEHICLE_SYSID, proto.COMPANION_COMPID)
    truth = tmp_path / "truth.csv"
    veh = sim_vehicle("--airborne", "--start", "0,0,-3", "--out", f"127.0.0.1:{out_port}",
                      "--log", str(truth), gcs=gcs_port, companion=comp_port)
    assert wait_msg(comp, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=20) is not None, veh.output()
    stream = _OverrideStream(comp, HOVER)
    stream.start()
    try:
        before = wait_msg(listener, "ACTUATOR_OUTPUT_STATUS", timeout=3)
        assert before is not None and min(before.actuator[0:4]) > 0.8 * AF.hover_thrust

        async def scenario():
            async with _Ground(gcs_port) as g:
                _drain(listener)  # only samples from the inject on count below
                return await FailureAsync(g.system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 2)
        assert _run(scenario(), 45) == FailureResult.SUCCESS
        # first-order spin-down (20 ms): ~0 N within 0.2 s, while three motors still run at
        # hover (the open-loop vehicle only crashes about 0.5 s later)
        dead = wait_msg(listener, "ACTUATOR_OUTPUT_STATUS", lambda m: m.actuator[1] < 1e-3, timeout=1.0)
    finally:
        stream.halt.set()
        stream.join(2)
    assert dead is not None, "motor 2 never read 0 N after the inject"
    thrust = dead.actuator[proto.AOS_THRUST]
    assert min(thrust[0], thrust[2], thrust[3]) > 0.8 * AF.hover_thrust, thrust
    assert int(dead.actuator[proto.AOS_MOTOR_OK]) == 0b1101
    assert veh.stop() == 0, veh.output()
    failures = [e for e in _events(truth) if e["kind"] == "failure"]
    assert [e["instance"] for e in failures] == ["2"], failures


@pytest.mark.timeout(60)
def test_mavsdk_failure_inject_denied_when_disabled(mavsdk_available, sim_vehicle, tmp_path):
    gcs_port = free_udp_port()
    truth = tmp_path / "truth.csv"
    veh = sim_vehicle("--param", "SYS_FAILURE_EN=0", "--log", str(truth), gcs=gcs_port)

    async def scenario():
        async with _Ground(gcs_port) as g:
            with pytest.raises(FailureError) as err:
                await FailureAsync(g.system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 2)
            return err.value.result
    assert _run(scenario(), 45) == FailureResult.DENIED
    assert veh.stop() == 0, veh.output()
    assert not [e for e in _events(truth) if e["kind"] == "failure"]
