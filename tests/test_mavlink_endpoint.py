"""The vehicle's MAVLink endpoint over real UDP, the vehicle as a real `python -m sim_vehicle` process.

pymavlink ``udpin`` clients play the GCS (system 255) and the companion
(system 1, component 191), as the real ones do.
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from t3link import protocol as proto
from t3link.airframe import load_airframe
from pymavlink.dialects.v20 import common as mav

from conftest import wait_msg

AF = load_airframe("inverted")
HOVER_FRAC = AF.hover_thrust / AF.F_max


def _link(mav_client, sim_vehicle, *args):
    """GCS and companion clients plus a vehicle sending to them; both have heard its heartbeat."""
    gcs_port, comp_port = _ports()
    gcs = mav_client(gcs_port, 255, 190)
    comp = mav_client(comp_port, proto.VEHICLE_SYSID, proto.COMPANION_COMPID)
    veh = sim_vehicle(*args, gcs=gcs_port, companion=comp_port)
    for c in (gcs, comp):
        hb = wait_msg(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1,
                      timeout=20)
        assert hb is not None, f"no heartbeat from the vehicle; its output:\n{veh.output()}"
    return veh, gcs, comp


def _ports():
    from conftest import free_udp_port
    a = free_udp_port()
    b = free_udp_port()
    while b == a:
        b = free_udp_port()
    return a, b


def _drain(conn):
    """Read away the telemetry backlog: a full socket buffer would drop the answer we wait for."""
    while conn.recv_match(blocking=False) is not None:
        pass


def _command(conn, command, *params, target=(1, 1), timeout=3.0):
    """COMMAND_LONG with retries (confirmation counts up), as a GCS does; the ACK's result or None."""
    p = list(params) + [0.0] * (7 - len(params))
    for confirmation in range(3):
        _drain(conn)
        conn.mav.command_long_send(target[0], target[1], command, confirmation, *p)
        ack = wait_msg(conn, "COMMAND_ACK", lambda m: m.command == command, timeout / 3)
        if ack is not None:
            return ack.result
    return None


def _param_set(conn, name, value, ptype=mav.MAV_PARAM_TYPE_REAL32, timeout=3.0):
    """PARAM_SET and the PARAM_VALUE echo (retried like a GCS does), or None."""
    for _ in range(3):
        _drain(conn)
        conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
        pv = wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == name, timeout / 3)
        if pv is not None:
            return pv
    return None


def _param_read(conn, name, timeout=3.0):
    for _ in range(3):
        _drain(conn)
        conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        pv = wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == name, timeout / 3)
        if pv is not None:
            return pv
    return None


def _pump(conn, seconds, controls=None, rate=250.0, types=None):
    """Stream ``controls`` (8 floats) at ``rate`` Hz for ``seconds`` while collecting messages."""
    got: dict[str, list] = {}
    end = time.monotonic() + seconds
    next_send = 0.0
    while time.monotonic() < end:
        now = time.monotonic()
        if controls is not None and now >= next_send:
            conn.mav.set_actuator_control_target_send(0, 0, 1, 1, controls)
            next_send = now + 1.0 / rate
        m = conn.recv_match(blocking=True, timeout=0.002)
        while m is not None:
            if types is None or m.get_type() in types:
                got.setdefault(m.get_type(), []).append(m)
            m = conn.recv_match(blocking=False)
    return got


def _hover(frac=HOVER_FRAC):
    return [frac] * 4 + [0.0] * 4


def test_heartbeat_within_one_second_with_identity_and_armed_flag(mav_client, sim_vehicle):
    veh, gcs, _ = _link(mav_client, sim_vehicle)
    t0 = time.monotonic()
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=1.2)
    assert hb is not None and time.monotonic() - t0 <= 1.15
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert _command(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.base_mode & 128, 2.5)
    assert hb is not None and hb.system_status == mav.MAV_STATE_ACTIVE


def _rate_hz(msgs) -> float:
    """Messages per second of vehicle time (time_boot_ms of the first and last)."""
    assert len(msgs) >= 3, len(msgs)
    return (len(msgs) - 1) / ((msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0)


def test_set_message_interval_rates_within_ten_percent(mav_client, sim_vehicle):
    veh, gcs, _ = _link(mav_client, sim_vehicle)
    assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000) == mav.MAV_RESULT_ACCEPTED  # 50 Hz
    assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 40000) == mav.MAV_RESULT_ACCEPTED  # 25 Hz
    assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 36, -1) == mav.MAV_RESULT_ACCEPTED  # off
    _pump(gcs, 0.2)
    got = _pump(gcs, 2.0, types={"ATTITUDE", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW"})
    # the rate on the vehicle's clock (what the vehicle was asked for), within 10 %; on a loaded
    # 2-core machine the vehicle may run a little slower than the wall clock, so the wall-clock
    # count is only a sanity bound
    assert _rate_hz(got["ATTITUDE"]) == pytest.approx(50.0, rel=0.10)
    assert _rate_hz(got["GLOBAL_POSITION_INT"]) == pytest.approx(25.0, rel=0.10)
    assert 50 <= len(got["ATTITUDE"]) <= 110 and 25 <= len(got["GLOBAL_POSITION_INT"]) <= 55
    assert "SERVO_OUTPUT_RAW" not in got
    # on vehicle time the spacing is exact
    ms = np.diff([m.time_boot_ms for m in got["ATTITUDE"]])
    assert np.median(ms) == 20
    # the SR_ parameter follows, and 0 restores the default (500 Hz, the IMU rate)
    pv = _param_read(gcs, "SR_ATTITUDE")
    assert pv is not None and pv.param_value == pytest.approx(50.0)
    assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == mav.MAV_RESULT_ACCEPTED
    pv = _param_read(gcs, "SR_ATTITUDE")
    assert pv.param_value == pytest.approx(AF.imu.rate_hz)
    # a rate set through the parameter works the same way
    assert _param_set(gcs, "SR_GLOBAL_POS", 5.0).param_value == 5.0
    _pump(gcs, 0.2)
    got = _pump(gcs, 2.0, types={"GLOBAL_POSITION_INT"})
    assert _rate_hz(got["GLOBAL_POSITION_INT"]) == pytest.approx(5.0, rel=0.10)
    assert 5 <= len(got["GLOBAL_POSITION_INT"]) <= 11


def test_inject_failure_zeroes_that_motor_only(mav_client, sim_vehicle):
    veh, gcs, comp = _link(mav_client, sim_vehicle, "--airborne", "--start", "0,0,-3")
    _pump(comp, 0.3, _hover())
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, proto.FAILURE_UNIT_MOTOR, proto.FAILURE_TYPE_OFF, 2) \
        == mav.MAV_RESULT_ACCEPTED
    got = _pump(comp, 0.3, _hover(), types={"ACTUATOR_OUTPUT_STATUS", "STATUSTEXT"})
    # first-order spin-down (tau 20 ms): ~0 after 0.15 s, while the uncontrolled vehicle
    # (no controller here) only crashes after ~0.5 s; so some sample shows 0 N next to 3 live motors
    dead = [m for m in got["ACTUATOR_OUTPUT_STATUS"] if m.actuator[1] < 1e-3]
    assert dead, [m.actuator[0:4] for m in got["ACTUATOR_OUTPUT_STATUS"][-3:]]
    thrust = dead[0].actuator[proto.AOS_THRUST]
    assert min(thrust[0], thrust[2], thrust[3]) > 0.8 * AF.hover_thrust, thrust
    assert all(int(m.actuator[proto.AOS_MOTOR_OK]) == 0b1101 for m in dead)
    texts = [m.text for m in got.get("STATUSTEXT", [])]
    assert any("motor 2 failed" in t for t in texts), texts
    # restore: type OK brings it back
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, proto.FAILURE_UNIT_MOTOR, proto.FAILURE_TYPE_OK, 2) \
        == mav.MAV_RESULT_ACCEPTED
    # out-of-range instance and unsupported unit/type
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 1, 5) == mav.MAV_RESULT_DENIED
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 102, 1, 1) == mav.MAV_RESULT_UNSUPPORTED
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 3, 1) == mav.MAV_RESULT_UNSUPPORTED


def test_failure_injection_gated_by_sys_failure_en(mav_client, sim_vehicle):
    veh, gcs, _ = _link(mav_client, sim_vehicle)
    pv = _param_set(gcs, proto.PARAM_FAILURE_EN, 0.0, mav.MAV_PARAM_TYPE_INT32)
    assert pv is not None and pv.param_value == 0.0 and pv.param_type == mav.MAV_PARAM_TYPE_INT32
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 1, 2) == mav.MAV_RESULT_DENIED
    # an unknown name changes nothing and says so
    _drain(gcs)
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    st = wait_msg(gcs, "STATUSTEXT", lambda m: "NO_SUCH_PARAM" in m.text, 3)
    assert st is not None and st.severity <= mav.MAV_SEVERITY_ERROR
    # an out-of-range value is refused and the unchanged value echoed
    pv = _param_set(gcs, proto.PARAM_FAILURE_EN, 7.0, mav.MAV_PARAM_TYPE_INT32)
    assert pv.param_value == 0.0
    # PX4-style bytewise INT32 encoding of 1 is understood, and injection works again
    bytewise_one = float(np.frombuffer(np.int32(1).tobytes(), np.float32)[0])
    pv = _param_set(gcs, proto.PARAM_FAILURE_EN, bytewise_one, mav.MAV_PARAM_TYPE_INT32)
    assert pv.param_value == 1.0
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 1, 2) == mav.MAV_RESULT_ACCEPTED
    # the whole list: every parameter once, indices 0..n-1 (less telemetry, so nothing drops)
    for mid in (105, 31, 30, 375):
        assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == mav.MAV_RESULT_ACCEPTED
    _drain(gcs)
    gcs.mav.param_request_list_send(1, 1)
    seen = {}
    end = time.monotonic() + 3
    while time.monotonic() < end:
        m = wait_msg(gcs, "PARAM_VALUE", timeout=0.5)
        if m is None:
            break
        seen[m.param_index] = (m.param_id, m.param_count)
    count = next(iter(seen.values()))[1]
    assert sorted(seen) == list(range(count))
    names = {v[0] for v in seen.values()}
    assert {"SYS_FAILURE_EN", "COM_OVR_TIMEOUT", "SR_HIGHRES_IMU", "SR_ATTITUDE"} <= names


def test_commands_unknown_nan_and_autopilot_version(mav_client, sim_vehicle):
    veh, gcs, _ = _link(mav_client, sim_vehicle)
    assert _command(gcs, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_UNSUPPORTED
    assert _command(gcs, 31999) == mav.MAV_RESULT_UNSUPPORTED
    assert _command(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, math.nan) == mav.MAV_RESULT_DENIED
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 1, math.nan) == mav.MAV_RESULT_DENIED
    assert _command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, 1000) == mav.MAV_RESULT_DENIED
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 148) == mav.MAV_RESULT_ACCEPTED
    av = wait_msg(gcs, "AUTOPILOT_VERSION", timeout=3)
    assert av is not None and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 245) == mav.MAV_RESULT_ACCEPTED
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 24) == mav.MAV_RESULT_UNSUPPORTED  # GPS_RAW_INT: no GPS
    assert _command(gcs, mav.MAV_CMD_REQUEST_MESSAGE, 60000) == mav.MAV_RESULT_DENIED  # no such message


def test_disarmed_ignores_overrides(mav_client, sim_vehicle):
    veh, gcs, comp = _link(mav_client, sim_vehicle)
    got = _pump(comp, 0.5, [0.9] * 4 + [0.5, 0.5, 0, 0], types={"ACTUATOR_OUTPUT_STATUS", "EXTENDED_SYS_STATE"})
    aos = got["ACTUATOR_OUTPUT_STATUS"][-1]
    assert list(aos.actuator[0:6]) == [0.0] * 6
    assert got["EXTENDED_SYS_STATE"][-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    # armed, the same override spins the motors (so the check above can fail)
    assert _command(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    got = _pump(comp, 0.3, [0.3] * 4 + [0.0] * 4, types={"ACTUATOR_OUTPUT_STATUS"})
    assert min(got["ACTUATOR_OUTPUT_STATUS"][-1].actuator[0:4]) > 0.25 * AF.F_max


def test_stopped_override_stream_zeroes_motors_and_says_so(mav_client, sim_vehicle):
    veh, gcs, comp = _link(mav_client, sim_vehicle)
    assert _command(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    got = _pump(comp, 0.4, [0.3] * 4 + [0.0] * 4, types={"ACTUATOR_OUTPUT_STATUS"})
    assert min(got["ACTUATOR_OUTPUT_STATUS"][-1].actuator[0:4]) > 3.0
    got = _pump(comp, 0.6, None, types={"ACTUATOR_OUTPUT_STATUS", "STATUSTEXT"})
    assert max(got["ACTUATOR_OUTPUT_STATUS"][-1].actuator[0:4]) < 0.01
    assert any("no actuator override" in m.text for m in got.get("STATUSTEXT", []))


def _lockstep_samples(mav_client, sim_vehicle, seed, n, extra=()):
    """Answer ``n`` HIGHRES_IMU samples of a lockstep vehicle; return the samples seen."""
    veh, gcs, comp = _link(mav_client, sim_vehicle, "--lockstep", "--seed", str(seed), *extra)
    samples = []
    while len(samples) < n:
        m = wait_msg(comp, "HIGHRES_IMU", lambda m: not samples or m.time_usec > samples[-1].time_usec, 3)
        assert m is not None, "lockstep vehicle stopped sending samples"
        samples.append(m)
        comp.mav.set_actuator_control_target_send(m.time_usec, 0, 1, 1, [0.0] * 8)
    return veh, gcs, comp, samples


def test_lockstep_waits_for_answers_and_advances_one_sample_each(mav_client, sim_vehicle):
    veh, gcs, comp, samples = _lockstep_samples(mav_client, sim_vehicle, 3, 50)
    times = [m.time_usec for m in samples]
    assert times == [2000 * k for k in range(50)]  # exactly one sample (2 ms) per answer
    # no answer: the vehicle does not advance, it re-sends the current sample every 0.2 s
    got = _pump(comp, 0.7, None, types={"HIGHRES_IMU", "HEARTBEAT"})
    later = {m.time_usec for m in got["HIGHRES_IMU"]}
    assert later == {times[-1] + 2000}
    assert 2 <= len(got["HIGHRES_IMU"]) <= 5
    # a stale answer (an old time_usec) does not step it either
    comp.mav.set_actuator_control_target_send(times[-1], 0, 1, 1, [0.0] * 8)
    got = _pump(comp, 0.3, None, types={"HIGHRES_IMU"})
    assert {m.time_usec for m in got.get("HIGHRES_IMU", [])} <= {times[-1] + 2000}
    # heartbeats continue while it waits, at the GCS too
    assert wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 1.5) is not None


def test_lockstep_same_seed_gives_identical_samples(mav_client, sim_vehicle):
    def run(seed):
        veh, gcs, comp, samples = _lockstep_samples(mav_client, sim_vehicle, seed, 30)
        veh.stop()
        return [(m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro) for m in samples]
    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert a != c  # the noise does depend on the seed (so the equality above means something)


def test_routing_gcs_sees_companion_heartbeat_and_targeted_messages(mav_client, sim_vehicle):
    veh, gcs, comp = _link(mav_client, sim_vehicle)
    comp.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    comp.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"companion here")
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == proto.COMPANION_COMPID, 3)
    assert hb is not None and hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    assert wait_msg(gcs, "STATUSTEXT", lambda m: m.text == "companion here", 3) is not None
    # a command for the companion reaches it; the vehicle does not execute nor ACK it
    gcs.mav.command_long_send(1, proto.COMPANION_COMPID, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    cl = wait_msg(comp, "COMMAND_LONG", lambda m: m.target_component == proto.COMPANION_COMPID, 3)
    assert cl is not None and cl.get_srcSystem() == 255
    assert wait_msg(gcs, "COMMAND_ACK", timeout=0.5) is None
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 2)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # the vehicle's own ACK goes only to the asker, not to the companion
    assert _command(gcs, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_UNSUPPORTED
    assert wait_msg(comp, "COMMAND_ACK", timeout=0.5) is None


def test_telemetry_ordering_and_content(mav_client, sim_vehicle):
    """Per sample HIGHRES_IMU comes last; ACTUATOR_OUTPUT_STATUS carries the documented layout."""
    veh, gcs, comp = _link(mav_client, sim_vehicle, "--lockstep")
    order = []
    last_imu = None
    while len(order) < 400:
        m = comp.recv_match(blocking=True, timeout=2)
        assert m is not None
        if m.get_srcComponent() != 1:
            continue
        order.append(m)
        if m.get_type() == "HIGHRES_IMU" and (last_imu is None or m.time_usec > last_imu):
            last_imu = m.time_usec
            comp.mav.set_actuator_control_target_send(m.time_usec, 0, 1, 1, [0.0] * 8)
    # the messages of the sample at time T precede the HIGHRES_IMU of T
    imu_idx = [i for i, m in enumerate(order) if m.get_type() == "HIGHRES_IMU"]
    for a, b in zip(imu_idx, imu_idx[1:]):
        between = {m.get_type() for m in order[a + 1:b]}
        if "ATTITUDE_QUATERNION" in between:
            aq = next(m for m in order[a + 1:b] if m.get_type() == "ATTITUDE_QUATERNION")
            assert aq.time_boot_ms * 1000 == order[b].time_usec
    aos = next(m for m in order if m.get_type() == "ACTUATOR_OUTPUT_STATUS")
    assert aos.active == proto.AOS_COUNT and int(aos.actuator[proto.AOS_MOTOR_OK]) == 0b1111
    lp = [m for m in order if m.get_type() == "LOCAL_POSITION_NED"]
    assert lp and abs(lp[-1].z) < 0.01  # on the ground
    # the mocap pose is older than the sample by the latency
    imu_before = [m for m in order if m.get_type() == "HIGHRES_IMU"]
    assert lp[-1].time_boot_ms <= imu_before[-1].time_usec // 1000


def test_cli_duration_log_and_scheduled_failure(mav_client, sim_vehicle, tmp_path):
    log = tmp_path / "truth.csv"
    veh, gcs, comp = _link(mav_client, sim_vehicle, "--airborne", "--duration", "0.6", "--log", str(log),
                           "--fail", "motor3@0.2", "--fail", "motor3:ok@0.4")
    texts = []
    end = time.monotonic() + 10
    while veh.alive and time.monotonic() < end:
        m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            texts.append(m.text)
    assert veh.proc.wait(5) == 0
    ev = (tmp_path / "truth.events.csv").read_text()
    assert "failure,3," in ev and "restore,3," in ev
    rows = np.genfromtxt(log, delimiter=",", names=True)
    assert rows["t"][-1] == pytest.approx(0.6, abs=0.005)
    assert any("motor 3 failed" in t for t in texts)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_closes_logs_and_exits_zero(mav_client, sim_vehicle, tmp_path, sig):
    log = tmp_path / "truth.csv"
    veh, gcs, comp = _link(mav_client, sim_vehicle, "--log", str(log))
    time.sleep(0.3)
    assert veh.stop(sig) == 0
    rows = np.genfromtxt(log, delimiter=",", names=True)
    assert len(rows) > 10 and np.all(np.isfinite(rows["t"]))


def _cli(*args, timeout=30):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "sim_vehicle", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def test_cli_help_has_examples():
    r = _cli("--help")
    assert r.returncode == 0
    assert "examples:" in r.stdout and "--fail" in r.stdout and "--lockstep" in r.stdout
    assert "docs/mavlink.md" in r.stdout


@pytest.mark.parametrize("args, name", [
    (["--fail", "motor7@3"], "--fail"),
    (["--fail", "motor2"], "--fail"),
    (["--gcs", "localhost"], "--gcs"),
    (["--companion", "127.0.0.1:99999"], "--companion"),
    (["--start", "1,2"], "--start"),
    (["--start", "0,0,-1"], "--start"),  # in the air but not --airborne
    (["--airborne", "--start", "0,0,0"], "--start"),
    (["--seed", "-1"], "--seed"),
    (["--duration", "0"], "--duration"),
    (["--param", "SYS_FAILURE_EN"], "--param"),
    (["--param", "NO_SUCH=1", "--duration", "0.01"], "--param"),
    (["--frobnicate"], "--frobnicate"),
])
def test_cli_bad_arguments_exit_2_naming_the_argument(args, name):
    r = _cli(*args)
    assert r.returncode == 2, r.stderr
    assert name in r.stderr, r.stderr


def test_cli_missing_airframe_is_one_clear_line():
    r = _cli("--airframe", "/nonexistent/frame.toml", "--quiet")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "/nonexistent/frame.toml" in lines[0] and "not found" in lines[0]


def test_cli_replay_subcommand_dispatches():
    r = _cli("replay", "--help")
    assert r.returncode == 0 and "replay" in r.stdout


def test_cli_param_at_start_is_applied(mav_client, sim_vehicle):
    veh, gcs, _ = _link(mav_client, sim_vehicle, "--param", "SYS_FAILURE_EN=0", "--param", "COM_OVR_TIMEOUT=0.5")
    assert _param_read(gcs, "SYS_FAILURE_EN").param_value == 0.0
    assert _param_read(gcs, "COM_OVR_TIMEOUT").param_value == pytest.approx(0.5)
    assert _command(gcs, mav.MAV_CMD_INJECT_FAILURE, 101, 1, 1) == mav.MAV_RESULT_DENIED


def test_router_rules():
    from sim_vehicle.routing import Router
    gcs, comp, other = ("127.0.0.1", 1), ("127.0.0.1", 2), ("127.0.0.1", 3)
    r = Router(1, 1, [gcs, comp])
    assert r.learn(255, 190, gcs) and r.learn(1, 191, comp)
    assert not r.learn(1, 1, other)  # an impostor of the vehicle is refused
    assert other not in r.links()
    rt = r.route(comp, None, None)  # broadcast message from the companion
    assert rt.local and rt.forward == (gcs,)
    rt = r.route(gcs, 1, 1)  # for the vehicle alone
    assert rt.local and rt.forward == ()
    rt = r.route(gcs, 1, 191)  # for the companion only
    assert not rt.local and rt.forward == (comp,)
    rt = r.route(gcs, 1, 0)  # every component of system 1
    assert rt.local and rt.forward == (comp,)
    rt = r.route(comp, 7, 1)  # a system never seen: dropped
    assert not rt.local and rt.forward == ()
    rt = r.route(comp, 255, 0)  # the GCS system
    assert not rt.local and rt.forward == (gcs,)


def test_stream_schedule_is_exact_on_vehicle_time():
    from sim_vehicle.streams import StreamTable
    t = StreamTable(500.0)
    t.set_interval_us(30, 1e6 / 300.0, 0.0)  # 300 Hz: not a multiple of the 2 ms sample
    t.set_interval_us(33, 40000, 0.0)  # 25 Hz
    n30 = n33 = 0
    for k in range(5000):  # 10 s of samples
        now = k * 0.002
        n30 += t.due(30, now)
        n33 += t.due(33, now)
    assert n30 == 3000 and n33 == 250
    t.set_interval_us(30, 100, 0.0)  # faster than the IMU: capped
    assert t.rate_hz(30) == 500.0
    t.set_interval_us(30, -1, 0.0)
    assert not t.due(30, 100.0) and t.rate_hz(30) == 0.0
    with pytest.raises(ValueError):
        t.set_interval_us(30, -5, 0.0)
