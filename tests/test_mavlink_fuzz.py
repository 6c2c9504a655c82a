"""Malformed input: random bytes, truncated packets, bad CRCs, another dialect, hostile field values.

Two levels: 10,000 datagrams over real UDP into a real `python -m sim_vehicle`
process (it must neither crash nor stall: heartbeats and ACKs afterwards), and
a hypothesis property on the endpoint's datagram handler in-process (every
garbage datagram is survived and the next valid command is still answered).
"""
from __future__ import annotations

import math
import random
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from t3link import protocol as proto  # noqa: F401  (MAVLINK20 before pymavlink)
from t3link.airframe import load_airframe
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav

from conftest import free_udp_port, wait_msg
from sim_vehicle.mavlink_endpoint import VehicleEndpoint
from sim_vehicle.vehicle import Vehicle



def _packer(sysid=255, compid=190):
    return mav.MAVLink(None, sysid, compid)


def _valid_packets(rng: random.Random) -> list[bytes]:
    """Well-framed packets, many with hostile contents."""
    p = _packer(rng.randrange(256), rng.randrange(256))
    nan, inf = math.nan, math.inf
    weird = [nan, inf, -inf, 1e38, -1e38, 0.0, 1.0, -1.0, 420.0, 101.0]
    msgs = [
        mav.MAVLink_command_long_message(1, 1, rng.choice([400, 420, 511, 512, 0, 65535, rng.randrange(65536)]),
                                         rng.randrange(256), *[rng.choice(weird) for _ in range(7)]),
        mav.MAVLink_set_actuator_control_target_message(rng.randrange(2**63), rng.randrange(256), 1, 1,
                                                        [rng.choice(weird) for _ in range(8)]),
        mav.MAVLink_param_set_message(1, 1, bytes(rng.randrange(1, 256) for _ in range(16)),
                                      rng.choice(weird), rng.randrange(256)),
        mav.MAVLink_param_set_message(1, 1, b"SR_HIGHRES_IMU", rng.choice(weird), 9),
        mav.MAVLink_param_request_read_message(1, 1, b"\xff\xfe", rng.randrange(-32768, 32768)),
        mav.MAVLink_param_request_list_message(rng.randrange(256), rng.randrange(256)),
        mav.MAVLink_heartbeat_message(rng.randrange(256), rng.randrange(256), 0, 0, 0, 3),
        mav.MAVLink_statustext_message(6, bytes(rng.randrange(256) for _ in range(50))),
        mav.MAVLink_command_int_message(1, 1, 0, rng.randrange(65536), 0, 0, nan, inf, 0, 0, 0, 0, nan),
    ]
    return [m.pack(p) for m in msgs]


def _garbage(rng: random.Random, valid: list[bytes]) -> bytes:
    kind = rng.randrange(8)
    pkt = rng.choice(valid)
    if kind == 0:  # random bytes
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
    if kind == 1:  # truncated
        return pkt[:rng.randrange(0, len(pkt))]
    if kind == 2:  # one flipped byte (bad CRC or bad header)
        i = rng.randrange(len(pkt))
        return pkt[:i] + bytes([pkt[i] ^ (1 << rng.randrange(8))]) + pkt[i + 1:]
    if kind == 3:  # another dialect (ardupilotmega-only message ids)
        p = apm.MAVLink(None, 255, 190)
        m = rng.choice([apm.MAVLink_rally_point_message(1, 1, 0, 1, 1, 2, 3, 4, 5, 0),
                        apm.MAVLink_meminfo_message(1, 2, 3)])
        return m.pack(p)
    if kind == 4:  # header that promises more than there is
        return bytes([0xFD, 255, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(rng.randrange(256) for _ in range(20))
    if kind == 5:  # several packets glued, one of them broken
        return pkt + rng.choice(valid)[:-3] + rng.choice(valid)
    if kind == 6:  # MAVLink 1 framing of random payload
        body = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        return bytes([0xFE, len(body), 0, 255, 0, rng.randrange(256)]) + body + b"\x00\x00"
    return pkt  # a valid (hostile-content) packet now and then


def test_ten_thousand_garbled_datagrams_neither_crash_nor_stall(mav_client, sim_vehicle):
    gcs_port, comp_port = free_udp_port(), free_udp_port()
    gcs = mav_client(gcs_port, 255, 190)
    veh = sim_vehicle(gcs=gcs_port, companion=comp_port)
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=20)
    assert hb is not None, veh.output()
    vehicle_addr = next(iter(gcs.clients))
    rng = random.Random(1234)
    valid = _valid_packets(rng)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(10_000):
            if i % 50 == 0:
                valid = _valid_packets(rng)
            if i % 200 == 0:
                time.sleep(0.005)  # let the vehicle's buffer drain: we want them parsed, not dropped
            s.sendto(_garbage(rng, valid), vehicle_addr)
    assert veh.alive, veh.output()
    t0 = time.monotonic()
    while gcs.recv_match(blocking=False) is not None and time.monotonic() - t0 < 5:
        pass
    assert wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=2.5) is not None
    for confirmation in range(3):
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, confirmation, 148, 0, 0, 0, 0, 0, 0)
        ack = wait_msg(gcs, "COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE, 1.5)
        if ack is not None:
            break
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    # it counted what it dropped (SYS_STATUS.errors_comm)
    ss = wait_msg(gcs, "SYS_STATUS", lambda m: m.errors_comm > 0, timeout=3)
    assert ss is not None and ss.errors_comm > 1000
    assert veh.alive


@pytest.fixture(scope="module")
def endpoint_and_client():
    ep = VehicleEndpoint(Vehicle(load_airframe("inverted")), outputs=[], bind=("127.0.0.1", 0))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(1.0)
    yield ep, client
    client.close()
    ep.close()


def _ack_for(client, command: int):
    parser = mav.MAVLink(None, 0, 0)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        data, _ = client.recvfrom(65535)
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                return m
    return None


_VALID = _valid_packets(random.Random(7))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(
    st.binary(max_size=400),
    st.sampled_from(_VALID).flatmap(lambda p: st.tuples(st.just(p), st.integers(0, len(p) - 1), st.integers(0, 255))
                                    .map(lambda t: t[0][:t[1]] + bytes([t[2]]) + t[0][t[1] + 1:])),
    st.sampled_from(_VALID).flatmap(lambda p: st.integers(0, len(p)).map(lambda n: p[:n])),
))
def test_any_datagram_is_survived_and_the_next_command_answered(endpoint_and_client, data):
    ep, client = endpoint_and_client
    addr = client.getsockname()
    ep.handle_datagram(data, addr)
    cmd = mav.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(_packer())
    ep.handle_datagram(cmd, addr)
    ack = _ack_for(client, 31999)
    assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED


def test_garbage_before_a_valid_packet_in_one_datagram(endpoint_and_client):
    """The parser resyncs inside a datagram: junk without frame markers, then a command."""
    ep, client = endpoint_and_client
    junk = bytes(b for b in range(256) if b not in (0xFD, 0xFE)) * 2
    cmd = mav.MAVLink_command_long_message(1, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0).pack(_packer())
    before = ep.bad_datagrams
    ep.handle_datagram(junk + cmd, client.getsockname())
    ack = _ack_for(client, 31998)
    assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
    assert ep.bad_datagrams == before + 1


def test_nan_override_is_ignored_with_one_statustext(endpoint_and_client):
    ep, client = endpoint_and_client
    v = ep.vehicle
    v.set_command([0.2] * 4, [0.0, 0.0])
    p = _packer(1, 191)
    bad = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [math.nan] + [0.5] * 7).pack(p)
    ep.router.learn(255, 190, client.getsockname())  # so the STATUSTEXT has somewhere to go
    ep._notice_t.clear()
    for _ in range(20):
        ep.handle_datagram(bad, client.getsockname())
    assert list(v.act.cmd_thrust) == [0.2] * 4  # unchanged
    texts = []
    client.settimeout(0.2)
    try:
        parser = mav.MAVLink(None, 0, 0)
        while True:
            data, _ = client.recvfrom(65535)
            texts += [m.text for m in parser.parse_buffer(data) or [] if m.get_type() == "STATUSTEXT"]
    except socket.timeout:
        pass
    finally:
        client.settimeout(1.0)
    assert sum("NaN" in t for t in texts) == 1, texts
    # out of range is clipped, not refused
    ok = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [7.0, -3.0, 0.5, 0.5, 9.0, -9.0, 0, 0]).pack(p)
    ep.handle_datagram(ok, client.getsockname())
    assert list(v.act.cmd_thrust) == [1.0, 0.0, 0.5, 0.5] and list(v.act.cmd_servo) == [1.0, -1.0]


def test_header_fields_do_not_matter_for_survival():
    """A frame with a valid CRC for an unknown id (other dialect) is counted, not routed or crashed on."""
    ep = VehicleEndpoint(Vehicle(load_airframe("inverted")), outputs=[], bind=("127.0.0.1", 0))
    try:
        pkt = apm.MAVLink_meminfo_message(1, 2, 3).pack(apm.MAVLink(None, 255, 190))
        ep.handle_datagram(pkt, ("127.0.0.1", 9))
        assert ep.unknown_messages == 1
        assert ep.router.links() == []  # an unknown message teaches no route
        ep.handle_datagram(struct.pack("<B", 0xFD), ("127.0.0.1", 9))
        assert ep.bad_datagrams == 1
    finally:
        ep.close()
