"""The companion's MAVLink link over real loopback UDP with real MAVLink 2 packets.

The vehicle side here is a small pymavlink sender/responder written in the
test (``FakeVehicle``), so every codec piece is checked against packets a
third party built, independent of sim_vehicle's endpoint.
"""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from t3link import protocol as P
from pymavlink import mavutil

from t3link.companion import Companion, LinkTiming
from t3link.flight_plan import FlightPlan, Phase, min_jerk
from t3link.link import (ArmDenied, BadUrlError, CommandTimeout, Connection, NoVehicleError,
                         StatusReporter, Telemetry, fault_mask, pack_controls, parse_url,
                         read_flight_log)
from t3link.link.actuators import ActuatorSender
from t3link.types import ActuatorCommand, ControllerStatus, Reference, VehicleState

mavlink = mavutil.mavlink
pytestmark = pytest.mark.timeout(60)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class FakeVehicle:
    """A vehicle-side pymavlink endpoint (system 1, component 1) in a thread.

    Sends to the companion's port; answers COMMAND_LONG with ``results[cmd]``
    (default ACCEPTED; None = never answer); records what it receives. In
    ``lockstep`` it sends one sample burst, waits for the override echoing its
    time_usec, then steps.
    """

    def __init__(self, port: int, results=None, lockstep=False, heartbeat=True):
        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                              source_component=1)
        self.results = results or {}
        self.lockstep = lockstep
        self.heartbeat = heartbeat
        self.commands: list = []
        self.overrides: list = []
        self.heartbeats: list = []
        self.other: list = []
        self.k = 0  # sample index
        self.paused = threading.Event()
        self.stop = threading.Event()
        self.nan_every = 0
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------- sending
    def send_heartbeat(self, armed=False):
        self.mav.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 0,
                                    mavlink.MAV_STATE_STANDBY)

    def send_sample(self, k: int, *, pos=(0.0, 0.0, 0.0), nan=False):
        m = self.mav.mav
        t_us = 1000 + 2000 * k
        m.attitude_quaternion_send(t_us // 1000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)
        act = [0.0] * 32
        act[P.AOS_MOTOR_OK] = 15.0
        m.actuator_output_status_send(t_us, P.AOS_COUNT, act)
        if k % 5 == 0:
            m.local_position_ned_send(max(t_us // 1000 - 10, 0), *pos, 0.0, 0.0, 0.0)
        g = math.nan if nan else 0.0
        m.highres_imu_send(t_us, 0.0, 0.0, -9.81, g, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
        return t_us

    # ----------------------------------------------------------- receiving
    def poll(self, timeout=0.01):
        msg = self.mav.recv_match(blocking=True, timeout=timeout)
        if msg is None:
            return None
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self.commands.append(msg)
            res = self.results.get(msg.command, mavlink.MAV_RESULT_ACCEPTED)
            if res is not None:
                self.mav.mav.command_ack_send(msg.command, res, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent())
        elif kind == "SET_ACTUATOR_CONTROL_TARGET":
            self.overrides.append(msg)
        elif kind == "HEARTBEAT":
            self.heartbeats.append(msg)
        else:
            self.other.append(msg)
        return msg

    # --------------------------------------------------------------- thread
    def start(self):
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def close(self):
        self.stop.set()
        if self._thread:
            self._thread.join(5)
        self.mav.close()

    def _run(self):
        next_hb = 0.0
        t_us = None
        sent_at = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if self.paused.is_set():  # the vehicle is "gone": silent, but drain its socket
                self.poll(0.01)
                next_hb = 0.0
                continue
            if self.heartbeat and now >= next_hb:
                self.send_heartbeat()
                next_hb = now + 0.2
            if self.lockstep:
                if t_us is None or now - sent_at > 0.5:  # (re)send the current sample
                    t_us = self.send_sample(self.k, nan=bool(self.nan_every and self.k % self.nan_every == 3))
                    sent_at = now
                msg = self.poll(0.05)
                if msg is not None and msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" \
                        and msg.time_usec == t_us:
                    self.k += 1
                    t_us = None
            else:
                self.poll(0.01)


@pytest.fixture
def port():
    return free_udp_port()


@pytest.fixture
def conn(port):
    c = Connection(f"udpin:127.0.0.1:{port}")
    yield c
    c.close()


# --------------------------------------------------------------- URLs
@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14540", "udpin://127.0.0.1:14540", "udpout:10.0.0.2:14550",
                                 "tcp:127.0.0.1:5760", "/dev/ttyUSB0,921600"])
def test_parse_url_accepts_the_usual_forms(url):
    scheme, rest = parse_url(url)
    assert scheme in ("udpin", "udpout", "tcp", "serial") and rest


@pytest.mark.parametrize("url", ["", "foo:1", "udpin:14540", "udpin:127.0.0.1:99999", "udpin:a b:1",
                                 "http://x:80"])
def test_parse_url_rejects_bad_urls_with_a_clear_error(url):
    with pytest.raises(BadUrlError, match="URL"):
        parse_url(url)


def test_unknown_host_is_a_bad_url_error():
    with pytest.raises(BadUrlError, match="cannot open"):
        Connection("udpin:no-such-host.invalid:14540")


# --------------------------------------------------------- discovery / commands
def test_wait_vehicle_hears_the_heartbeat_and_times_out_when_silent(conn, port):
    with pytest.raises(NoVehicleError, match="no vehicle heartbeat"):
        conn.wait_vehicle(0.3)
    v = FakeVehicle(port)
    v.send_heartbeat(armed=True)
    hb = conn.wait_vehicle(2.0)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and conn.vehicle_armed is True
    v.close()


def test_gcs_heartbeat_is_not_taken_for_the_vehicle(conn, port):
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    with pytest.raises(NoVehicleError):
        conn.wait_vehicle(0.3)
    gcs.close()


def test_arm_accepted_denied_and_unanswered(conn, port):
    v = FakeVehicle(port).start()
    conn.wait_vehicle(2.0)
    conn.arm()
    assert conn.vehicle_armed is True
    cmd = v.commands[-1]
    assert (cmd.command, cmd.param1, cmd.target_system, cmd.target_component) == (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1, 1)
    assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (1, 191)

    v.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = mavlink.MAV_RESULT_DENIED
    with pytest.raises(ArmDenied, match="ARM denied.*DENIED") as exc:
        conn.arm()
    assert exc.value.result == mavlink.MAV_RESULT_DENIED

    v.results[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] = None  # never answers
    n0 = len(v.commands)
    with pytest.raises(CommandTimeout, match="no COMMAND_ACK"):
        conn.set_message_interval(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 500.0, timeout=0.1, retries=2)
    time.sleep(0.1)
    tries = v.commands[n0:]
    assert len(tries) == 3 and [c.confirmation for c in tries] == [0, 1, 2]
    assert tries[0].param1 == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU and tries[0].param2 == 2000.0
    v.close()


def test_telemetry_that_arrives_during_a_command_is_kept(conn, port):
    """Lockstep would stall if the sample read while waiting for an ACK were lost."""
    v = FakeVehicle(port)
    v.send_heartbeat()
    conn.wait_vehicle(2.0)
    v.send_sample(0)
    v.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = mavlink.MAV_RESULT_ACCEPTED

    def answer():
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and not v.commands:
            v.poll(0.02)
    th = threading.Thread(target=answer)
    th.start()
    conn.arm()
    th.join()
    tel = Telemetry(conn)
    state = tel.next_state(0.5)
    assert state is not None and tel.last_time_usec == 1000
    v.close()


# ------------------------------------------------------------------ telemetry
def test_telemetry_decodes_each_message_into_the_state(conn, port):
    v = FakeVehicle(port)
    tel = Telemetry(conn)
    m = v.mav.mav
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q /= np.linalg.norm(q)
    m.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                     mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, 0)
    m.extended_sys_state_send(0, mavlink.MAV_LANDED_STATE_IN_AIR)
    m.attitude_quaternion_send(1000, *q, 0, 0, 0)
    act = [0.0] * 32
    act[0:4] = [3.0, 0.0, 3.1, 6.2]
    act[6:8] = [-0.5, 0.1]
    act[8:10] = [0.2, -0.3]
    act[P.AOS_MOTOR_OK] = float(0b1101)
    m.actuator_output_status_send(1_000_000, P.AOS_COUNT, act)
    m.local_position_ned_send(990, 1.0, 2.0, -1.5, 0.5, 0.0, -0.1)
    m.statustext_send(mavlink.MAV_SEVERITY_WARNING, b"motor 2 failed (OFF)")
    m.highres_imu_send(1_000_000, 0.1, 0.2, -9.7, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F)
    s = tel.next_state(1.0)
    assert s is not None
    assert s.t == pytest.approx(1.0) and tel.last_time_usec == 1_000_000
    assert np.allclose(s.gyro, [0.01, -0.02, 0.03], atol=1e-6)
    assert np.allclose(s.accel, [0.1, 0.2, -9.7], atol=1e-5)
    assert np.allclose(s.quaternion, q, atol=1e-6)
    assert s.euler[2] == pytest.approx(math.atan2(2 * (q[0] * q[3] + q[1] * q[2]),
                                                  1 - 2 * (q[2] ** 2 + q[3] ** 2)), abs=1e-6)
    # mocap 10 ms old: carried forward with its velocity
    assert np.allclose(s.position, [1.0 + 0.5 * 0.01, 2.0, -1.5 - 0.1 * 0.01], atol=1e-5)
    assert np.allclose(s.velocity, [0.5, 0.0, -0.1], atol=1e-6)
    assert np.allclose(s.motor_thrust, [3.0, 0.0, 3.1, 6.2], atol=1e-6)
    assert np.allclose(s.alpha, [-0.5, 0.1], atol=1e-6) and np.allclose(s.alpha_rate, [0.2, -0.3], atol=1e-6)
    assert list(s.motor_ok) == [True, False, True, True]
    assert s.armed is True and s.landed is False
    assert tel.texts and tel.texts[-1].text == "motor 2 failed (OFF)" and tel.texts[-1].source == (1, 1)
    v.close()


def test_nan_telemetry_never_reaches_the_state_and_every_sample_still_closes(conn, port):
    v = FakeVehicle(port)
    tel = Telemetry(conn)
    m = v.mav.mav
    m.attitude_quaternion_send(0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)
    m.local_position_ned_send(0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    m.highres_imu_send(2000, 0.0, 0.0, -9.81, 0.05, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
    good = tel.next_state(1.0)
    nan = math.nan
    m.attitude_quaternion_send(2, nan, 0.0, 0.0, 0.0, 0, 0, 0)
    m.local_position_ned_send(2, nan, 0.0, -1.0, 0.0, 0.0, 0.0)
    act = [nan] * 32
    m.actuator_output_status_send(4000, P.AOS_COUNT, act)
    m.highres_imu_send(4000, nan, 0.0, -9.81, nan, math.inf, 0.0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
    bad = tel.next_state(1.0)
    assert bad is not None and tel.last_time_usec == 4000  # still closes: lockstep gets its answer
    for field in ("position", "velocity", "quaternion", "euler", "gyro", "accel", "alpha"):
        assert np.all(np.isfinite(getattr(bad, field))), field
    assert np.allclose(bad.gyro, good.gyro) and np.allclose(bad.quaternion, good.quaternion)
    assert tel.dropped == 4
    v.close()


def test_a_resent_sample_closes_no_second_state(conn, port):
    """The lockstep vehicle re-sends its sample when the answer is late: the controller
    must not see the same instant twice, the answer goes out again instead."""
    v = FakeVehicle(port)
    tel = Telemetry(conn)
    repeated = []
    tel.on_repeat = repeated.append
    v.send_sample(0)
    v.send_sample(1)
    v.send_sample(1)  # re-sent
    v.send_sample(0)  # stale
    v.send_sample(2)
    got = []
    while (s := tel.next_state(0.3)) is not None:
        got.append(s.t)
    assert got == pytest.approx([0.001, 0.003, 0.005])
    assert repeated == [3000, 1000] and tel.repeats == 2
    v.close()


def test_latest_state_lets_the_newest_sample_win(conn, port):
    v = FakeVehicle(port)
    tel = Telemetry(conn)
    for k in range(3):
        v.send_sample(k)
    time.sleep(0.1)
    s = tel.latest_state(1.0)
    assert s.t == pytest.approx(0.005) and tel.last_time_usec == 5000 and tel.skipped == 2
    assert tel.latest_state(0.1) is None
    v.close()


def test_garbage_datagrams_between_samples_do_not_stop_the_telemetry(conn, port):
    """Random datagrams and broken MAVLink 2 frames (a 0xFD start with a random
    length) between real samples: every real sample still closes a state."""
    v = FakeVehicle(port)
    tel = Telemetry(conn)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(3)
    got = []
    for k in range(30):
        for i in range(20):  # fewer than the socket buffer holds: the kernel must not drop
            junk = bytes(rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8))
            raw.sendto(b"\xfd" + junk if i % 3 == 0 else junk, ("127.0.0.1", port))
        v.send_sample(k)
        s = tel.next_state(1.0)
        if s is not None:
            got.append(tel.last_time_usec)
    assert got == [1000 + 2000 * k for k in range(30)]
    assert conn.bad_packets > 300
    raw.close()
    v.close()


# ------------------------------------------------------------------ actuators
def test_pack_controls_layout_clipping_and_refusal():
    c = pack_controls(ActuatorCommand(thrust=np.array([0.1, 1.5, -0.2, 0.4]), servo=np.array([-2.0, 0.3])))
    assert c == pytest.approx([0.1, 1.0, 0.0, 0.4, -1.0, 0.3, 0.0, 0.0])
    with pytest.raises(ValueError, match="not finite"):
        pack_controls(ActuatorCommand(thrust=np.array([0.1, math.nan, 0.1, 0.1])))
    with pytest.raises(ValueError, match="4 thrusts"):
        pack_controls(ActuatorCommand(thrust=np.zeros(3)))


def test_override_goes_out_echoing_the_sample(conn, port):
    v = FakeVehicle(port)
    v.send_heartbeat()
    conn.wait_vehicle(2.0)  # learns the vehicle's address (udpin replies to its clients)
    sender = ActuatorSender(conn)
    sender.send(ActuatorCommand(thrust=np.array([0.25, 0.5, 0.75, 1.0]), servo=np.array([-0.5, 0.5])),
                123_456_789)
    msg = None
    deadline = time.monotonic() + 2
    while msg is None and time.monotonic() < deadline:
        m = v.poll(0.1)
        msg = m if m is not None and m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" else None
    assert msg is not None and msg.time_usec == 123_456_789 and msg.group_mlx == 0
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert list(msg.controls) == pytest.approx([0.25, 0.5, 0.75, 1.0, -0.5, 0.5, 0.0, 0.0])
    v.close()


# --------------------------------------------------------------------- status
def test_status_heartbeat_statustext_and_10hz_named_values(conn, port):
    v = FakeVehicle(port)
    v.send_heartbeat()
    conn.wait_vehicle(2.0)
    rep = StatusReporter(conn)
    st = ControllerStatus(mode=1, faulty=(2,), detect_time=26.012)
    published = sum(rep.tick(k * 0.002, st) for k in range(500))  # 1 s of samples at 500 Hz
    assert published == 10
    long = "FMD: motor 2 failed at t=26.012 s, Mode 1 fail-safe flight engaged (alpha_r -> -0.53)"
    rep.announce(long)
    got = []
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline:
        m = v.poll(0.1)
        if m is None and got:
            break
        if m is not None:
            got.append(m)
    hb = [m for m in v.heartbeats if m.get_srcComponent() == 191]
    assert hb and hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and hb[0].custom_mode == 1
    assert hb[0].system_status == mavlink.MAV_STATE_CRITICAL
    ints = [m for m in v.other if m.get_type() == "NAMED_VALUE_INT"]
    floats = [m for m in v.other if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert [m.name for m in ints[:2]] == [P.STATUS_MODE, P.STATUS_FAULTS]
    assert len(ints) == 20 and len(floats) == 10
    assert ints[0].value == 1 and ints[1].value == fault_mask((2,)) == 0b10
    assert floats[0].value == pytest.approx(26.012, abs=1e-4)
    assert [m.time_boot_ms for m in floats] == [0, 100, 200, 300, 400, 500, 600, 700, 800, 900]
    texts = [m for m in v.other if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 2 and texts[0].id == texts[1].id != 0 and [t.chunk_seq for t in texts] == [0, 1]
    assert texts[0].text + texts[1].text == long


# --------------------------------------------------------------- flight plan
def test_min_jerk_profile_ends_at_rest():
    assert min_jerk(0.0) == (0.0, 0.0) and min_jerk(1.0) == (1.0, 0.0)
    s, ds = min_jerk(0.5)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875)


def test_flight_plan_takes_off_holds_and_lands_smoothly():
    plan = FlightPlan((0.0, 0.0, -1.5), 0.0, climb_speed=0.5)
    st = VehicleState(position=np.zeros(3), landed=True)
    plan.start(0.0, np.zeros(3), 0.3)
    refs = [plan.reference(t, st) for t in np.arange(0, 4.0, 0.002)]
    z = np.array([r.position[2] for r in refs])
    assert z[0] == 0.0 and np.all(np.diff(z) <= 1e-12)  # climbs monotonically
    assert np.max(np.abs(np.diff(z))) / 0.002 <= 1.875 * 0.5 + 1e-6  # never faster than the ramp's peak
    assert refs[0].yaw == pytest.approx(0.3) and plan.phase == Phase.HOLD
    assert refs[-1].position == pytest.approx([0, 0, -1.5]) and refs[-1].yaw == 0.0
    plan.land(4.0)
    ref = plan.reference(5.0, VehicleState(position=np.array([0, 0, -1.2]), landed=False))
    assert plan.phase == Phase.LAND and -1.5 < ref.position[2] < 0 and ref.velocity[2] > 0
    flare = []
    for t in np.arange(5.0, 20.0, 0.01):
        r = plan.reference(t, VehicleState(position=np.array([0, 0, -1.0]), landed=False))
        if -0.29 < r.position[2] < 0.09:
            flare.append(r.velocity[2])
    assert flare and np.allclose(flare, 0.15)  # the last 0.3 m at the touchdown speed, whatever land_speed
    assert r.position[2] == pytest.approx(0.1) and r.velocity[2] == 0.0  # ends 0.1 m "below ground"
    assert plan.phase == Phase.LAND  # not down yet: still landing
    plan.reference(20.0, VehicleState(position=np.array([0, 0, 0.0]), landed=True))
    assert plan.done


def test_flight_plan_refuses_a_hold_point_underground():
    with pytest.raises(ValueError, match="not above the ground"):
        FlightPlan((0.0, 0.0, 0.5))


# -------------------------------------------------------------- the loop
class ConstantHover:
    """Test double: hover thrust, servos still; one announcement on the 100th sample."""

    def __init__(self):
        self.status = ControllerStatus()
        self.calls = 0
        self._ann = []
        self.nan_at = -1

    def update(self, t, state, reference):
        self.calls += 1
        if self.calls == 100:
            self.status = ControllerStatus(mode=1, faulty=(2,), detect_time=t)
            self._ann.append((t, "FMD: motor 2 failed, mode1"))
        th = math.nan if self.calls == self.nan_at else 0.4
        return ActuatorCommand(thrust=np.full(4, th), servo=np.zeros(2))

    def drain_announcements(self):
        out, self._ann = self._ann, []
        return out


def test_companion_answers_every_sample_once_survives_a_link_loss_and_lands(tmp_path, port):
    v = FakeVehicle(port, lockstep=True).start()
    v.nan_every = 97  # a broken IMU sample now and then
    conn = Connection(f"udpin:127.0.0.1:{port}")
    ctrl = ConstantHover()
    ctrl.nan_at = 50
    comp = Companion(conn, ctrl, FlightPlan((0, 0, -1.5)), lockstep=True, log_path=tmp_path / "c.jsonl",
                     timing=LinkTiming(link_timeout=0.5, resend_after=0.1, hold_rate=50))
    comp.setup(5.0)
    done = threading.Event()
    err = []

    def fly():
        try:
            comp.run(duration=1.0)
        except Exception as exc:  # pragma: no cover - reported below
            err.append(exc)
        done.set()
    th = threading.Thread(target=fly, daemon=True)
    th.start()
    while v.k < 200 and not done.is_set():
        time.sleep(0.01)
    n_rates = sum(c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for c in v.commands)
    v.paused.set()  # the vehicle goes silent
    time.sleep(0.9)
    stale = len(v.overrides)
    v.paused.clear()  # ... and comes back (heartbeats resume)
    done.wait(30)
    v.close()
    comp.close()
    conn.close()
    assert not err, err
    assert done.is_set()
    # exactly one answer per sample: the echoes the vehicle stepped on are 0..k-1 in order
    echoes = [o.time_usec for o in v.overrides]
    answered = sorted(set(echoes))
    assert answered == [1000 + 2000 * i for i in range(len(answered))]
    assert len(answered) >= v.k
    # during the silence the last command was repeated (same echo), a few times, not a flood
    repeats = len(echoes) - len(answered)
    assert 5 <= repeats <= 100, repeats
    assert stale > 0
    # the streams were requested again after the vehicle came back
    assert sum(c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for c in v.commands) >= 2 * n_rates
    cmds = [c.command for c in v.commands]
    assert cmds.count(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 2
    arm, disarm = [c for c in v.commands if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arm.param1 == 1.0 and disarm.param1 == 0.0
    # the NaN command was never sent
    assert all(np.all(np.isfinite(o.controls)) for o in v.overrides)
    samples, events = read_flight_log(tmp_path / "c.jsonl")
    texts = [e["text"] for e in events]
    assert any("link lost" in t for t in texts) and any("link restored" in t for t in texts)
    assert any(e["source"] == "controller" and "motor 2" in e["text"] for e in events)
    assert any("controller command refused" in t for t in texts)
    assert samples["mode"][-1] == 1 and samples["phase"][-1] == "landed"
    assert samples["t"].size == comp.cycles and np.all(np.diff(samples["t"]) > 0)
    assert samples["thrust"][-1] == pytest.approx([0, 0, 0, 0])  # landed: motors off


def test_stop_while_the_link_is_lost_gives_up_with_a_clear_error(port):
    from t3link.link import LinkLostError
    v = FakeVehicle(port, lockstep=True).start()
    conn = Connection(f"udpin:127.0.0.1:{port}")
    comp = Companion(conn, ConstantHover(), FlightPlan((0, 0, -1.5)), lockstep=True)
    comp.setup(5.0)
    err = []
    th = threading.Thread(target=lambda: _catch(err, comp.run), daemon=True)
    th.start()
    while v.k < 50:
        time.sleep(0.01)
    v.paused.set()
    deadline = time.monotonic() + 5
    while not comp.link_lost and time.monotonic() < deadline:
        time.sleep(0.02)
    assert comp.link_lost
    comp.request_land()
    th.join(5)
    v.close()
    conn.close()
    assert not th.is_alive() and err and isinstance(err[0], LinkLostError)
    assert "cannot land" in str(err[0])


def _catch(out: list, fn):
    try:
        fn()
    except Exception as exc:
        out.append(exc)
