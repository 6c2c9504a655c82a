"""Build the vehicle's MAVLink messages from one snapshot of a sample.

:func:`take_snapshot` reads the :class:`~sim_vehicle.vehicle.Vehicle` once
per IMU sample, drawing every sensor's noise in a fixed order that does not
depend on which streams are enabled (so a seed fixes the samples whatever the
stream rates). The ``build_*`` functions are pure: snapshot in, pymavlink
message object out; the endpoint packs and sends them.

Units on the wire are MAVLink's (SI unless the field says otherwise:
GLOBAL_POSITION_INT in degE7 / mm / cm/s / cdeg; SERVO_OUTPUT_RAW in µs PWM).
Times: HIGHRES_IMU.time_usec and ACTUATOR_OUTPUT_STATUS.time_usec are the
vehicle time of the sample in µs; time_boot_ms fields are vehicle time in ms,
except LOCAL_POSITION_NED / GLOBAL_POSITION_INT, whose time_boot_ms is the
time the (delayed) motion-capture pose was true.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from t3link import protocol as proto  # sets MAVLINK20 before pymavlink loads
from pymavlink.dialects.v20 import common as mav

from sim_vehicle import dynamics as dyn

__all__ = ["Snapshot", "take_snapshot", "Origin", "build_heartbeat", "build_sys_status",
           "build_highres_imu", "build_attitude_quaternion", "build_attitude",
           "build_actuator_output_status", "build_local_position_ned", "build_global_position_int",
           "build_extended_sys_state", "build_servo_output_raw", "build_autopilot_version",
           "build_home_position", "geodetic", "build_statustext", "BUILDERS", "STATUSTEXT_LEN"]

STATUSTEXT_LEN = 50  # characters per STATUSTEXT chunk
EARTH_RADIUS = 6_378_137.0  # m, WGS-84 equatorial; flat-earth projection around the origin
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 release (MAVLink semver packing)


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the local NED frame for GLOBAL_POSITION_INT."""
    lat: float = 47.397742  # deg (the PX4 SITL default, Zurich)
    lon: float = 8.545594  # deg
    alt: float = 488.0  # m AMSL at z = 0


@dataclass(frozen=True)
class Snapshot:
    t: float  # s, vehicle time of the sample
    time_usec: int  # µs, same instant
    gyro: np.ndarray  # rad/s, TP body FRD (measured)
    accel: np.ndarray  # m/s², specific force, TP body FRD (measured)
    quat: np.ndarray  # w, x, y, z, the attitude estimate (world from TP)
    euler: np.ndarray  # rad, roll pitch yaw of ``quat``
    mocap_t: float  # s, time the mocap pose was true
    position: np.ndarray  # m, NED (mocap)
    velocity: np.ndarray  # m/s, NED (mocap)
    encoders: np.ndarray  # α_r, α_p (rad), α̇_r, α̇_p (rad/s)
    thrust: np.ndarray  # N, as produced per motor
    torque: np.ndarray  # N m, servo torques as produced
    cmd_thrust: np.ndarray  # fraction of F_max, as commanded
    cmd_servo: np.ndarray  # fraction of the torque limit, as commanded
    motor_ok: int  # bitmask, bit i = motor i+1 healthy
    armed: bool
    landed: bool
    crashed: bool
    errors_comm: int  # malformed datagrams received so far
    load: float  # fraction of the sample period the loop was busy (0..1+)


def take_snapshot(vehicle, mocap_sample=None, errors_comm: int = 0, load: float = 0.0) -> Snapshot:
    """Read the vehicle at its current sample. ``mocap_sample`` is the latest motion-capture
    sample (the endpoint draws it on the mocap rate grid); None draws one now."""
    imu = vehicle.imu()
    q = vehicle.attitude_estimate()
    mc = mocap_sample if mocap_sample is not None else vehicle.mocap()
    a = vehicle.act
    ok = int(sum(1 << i for i in range(4) if vehicle.motor_ok[i]))
    return Snapshot(
        t=vehicle.t, time_usec=int(round(vehicle.t * 1e6)), gyro=imu.gyro, accel=imu.accel,
        quat=q, euler=np.asarray(dyn.quat_to_euler(q)), mocap_t=mc.t, position=mc.position,
        velocity=mc.velocity, encoders=vehicle.encoders(), thrust=a.thrust.copy(),
        torque=a.torque.copy(), cmd_thrust=a.cmd_thrust.copy(), cmd_servo=a.cmd_servo.copy(),
        motor_ok=ok, armed=bool(vehicle.armed), landed=bool(vehicle.landed),
        crashed=bool(vehicle.crashed), errors_comm=errors_comm, load=load)


def _ms(t: float) -> int:
    return max(0, int(round(t * 1000.0))) & 0xFFFFFFFF


def build_heartbeat(s: Snapshot | None, armed: bool, crashed: bool = False,
                    motor_ok: int = 0xF) -> mav.MAVLink_heartbeat_message:
    """HEARTBEAT: QUADROTOR / GENERIC; base_mode has SAFETY_ARMED when armed; system_status
    STANDBY (disarmed), ACTIVE (armed), CRITICAL (armed with a dead motor), EMERGENCY (crashed)."""
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    if crashed:
        status = mav.MAV_STATE_EMERGENCY
    elif not armed:
        status = mav.MAV_STATE_STANDBY
    elif motor_ok != 0xF:
        status = mav.MAV_STATE_CRITICAL
    else:
        status = mav.MAV_STATE_ACTIVE
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC, base, 0,
                                         status, 3)


_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_SENSOR_VISION_POSITION)


def build_sys_status(s: Snapshot) -> mav.MAVLink_sys_status_message:
    """SYS_STATUS: gyro, accel, motion capture (as VISION_POSITION) and motor outputs present;
    motor outputs unhealthy when a motor is dead. No battery model: voltage UINT16_MAX, current
    and remaining -1. errors_comm counts malformed datagrams (saturates at 65535)."""
    health = _SENSORS if s.motor_ok == 0xF and not s.crashed else _SENSORS & ~mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return mav.MAVLink_sys_status_message(
        _SENSORS, _SENSORS, health, min(1000, int(s.load * 1000)), 0xFFFF, -1, -1, 0,
        min(0xFFFF, s.errors_comm), 0, 0, 0, 0)


def build_highres_imu(s: Snapshot) -> mav.MAVLink_highres_imu_message:
    """HIGHRES_IMU of the TP IMU; fields_updated = accel and gyro (bits 0..5); no magnetometer."""
    a, g = s.accel, s.gyro
    return mav.MAVLink_highres_imu_message(
        s.time_usec, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]), float(g[2]),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F, 0)


def build_attitude_quaternion(s: Snapshot) -> mav.MAVLink_attitude_quaternion_message:
    q, g = s.quat, s.gyro
    return mav.MAVLink_attitude_quaternion_message(
        _ms(s.t), float(q[0]), float(q[1]), float(q[2]), float(q[3]),
        float(g[0]), float(g[1]), float(g[2]))


def build_attitude(s: Snapshot) -> mav.MAVLink_attitude_message:
    e, g = s.euler, s.gyro
    return mav.MAVLink_attitude_message(_ms(s.t), float(e[0]), float(e[1]), float(e[2]),
                                        float(g[0]), float(g[1]), float(g[2]))


def build_actuator_output_status(s: Snapshot) -> mav.MAVLink_actuator_output_status_message:
    """ACTUATOR_OUTPUT_STATUS in the layout of :mod:`t3link.protocol` (AOS_*)."""
    act = [0.0] * 32
    act[proto.AOS_THRUST] = [float(v) for v in s.thrust]
    act[proto.AOS_SERVO_TORQUE] = [float(v) for v in s.torque]
    act[proto.AOS_ALPHA] = [float(v) for v in s.encoders[0:2]]
    act[proto.AOS_ALPHA_RATE] = [float(v) for v in s.encoders[2:4]]
    act[proto.AOS_MOTOR_OK] = float(s.motor_ok)
    return mav.MAVLink_actuator_output_status_message(s.time_usec, proto.AOS_COUNT, act)


def build_local_position_ned(s: Snapshot) -> mav.MAVLink_local_position_ned_message:
    p, v = s.position, s.velocity
    return mav.MAVLink_local_position_ned_message(_ms(s.mocap_t), float(p[0]), float(p[1]), float(p[2]),
                                                  float(v[0]), float(v[1]), float(v[2]))


def geodetic(north: float, east: float, origin: Origin = Origin()) -> tuple[float, float]:
    """(lat, lon) in degrees of a local NED point (m), flat-earth around ``origin``;
    lon wrapped to [−180, 180): east of 180° is −180°, and next to a pole (cos lat → 0,
    where every longitude is the same place) the int32 degE7 field cannot overflow."""
    lat = origin.lat + math.degrees(north / EARTH_RADIUS)
    lon = origin.lon + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(origin.lat))))
    if not -180.0 <= lon < 180.0:  # only then: in range the value stays bit for bit
        lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon


def build_global_position_int(s: Snapshot, origin: Origin = Origin()) -> mav.MAVLink_global_position_int_message:
    """Flat-earth projection of the mocap position around ``origin``."""
    p, v = s.position, s.velocity
    lat, lon = geodetic(p[0], p[1], origin)
    hdg = int(round(math.degrees(s.euler[2]) * 100)) % 36000

    def _i16(x: float) -> int:
        return max(-32768, min(32767, int(round(x))))
    return mav.MAVLink_global_position_int_message(
        _ms(s.mocap_t), int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round((origin.alt - p[2]) * 1000)), int(round(-p[2] * 1000)),
        _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), hdg)


def build_extended_sys_state(s: Snapshot) -> mav.MAVLink_extended_sys_state_message:
    landed = mav.MAV_LANDED_STATE_ON_GROUND if s.landed else mav.MAV_LANDED_STATE_IN_AIR
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)


def build_servo_output_raw(s: Snapshot) -> mav.MAVLink_servo_output_raw_message:
    """SERVO_OUTPUT_RAW, PWM-like µs of what the outputs are driven with: motors 1..4 at
    1000 + 1000·command, servos 5..6 at 1500 + 500·command. Disarmed or crashed: motors 1000
    and servos 1500 (the outputs are off whatever the overrides say)."""
    live = s.armed and not s.crashed
    m = [1000 + int(round(1000 * c)) if live else 1000 for c in s.cmd_thrust]
    sv = [1500 + int(round(500 * c)) if live else 1500 for c in s.cmd_servo]
    return mav.MAVLink_servo_output_raw_message(s.time_usec & 0xFFFFFFFF, 0, *m, *sv, 0, 0)


def build_autopilot_version(uid: int = 1) -> mav.MAVLink_autopilot_version_message:
    caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
    return mav.MAVLink_autopilot_version_message(caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, uid)


def build_home_position(north: float, east: float, yaw: float, origin: Origin = Origin(),
                        time_usec: int = 0) -> mav.MAVLink_home_position_message:
    """HOME_POSITION (242): the ground point below the start, ``north``, ``east`` in m NED, z = 0
    (the ground), so its altitude is ``origin.alt`` -- the reference of GLOBAL_POSITION_INT's
    relative_alt (= -z). Global position by the same flat-earth projection as
    GLOBAL_POSITION_INT; q = the start heading ``yaw`` (rad) on flat ground; approach vector 0
    (no landing approach is planned). ``time_usec`` is vehicle time, µs.
    MAVSDK asks for it on connect (REQUEST_MESSAGE 242) and retries every second until it
    comes; its telemetry ``home`` and ``health.is_home_position_ok`` come from it."""
    lat, lon = geodetic(north, east, origin)
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    return mav.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(origin.alt * 1000)),
        float(north), float(east), 0.0, q, 0.0, 0.0, 0.0, time_usec)


def build_statustext(text: str, severity: int, chunk_id: int) -> list[mav.MAVLink_statustext_message]:
    """STATUSTEXT, split into 50-character chunks (MAVLink 2 id/chunk_seq) when longer.
    ``chunk_id`` (1..65535) groups the chunks of one long text; short texts use id 0."""
    raw = text.encode("ascii", errors="replace")
    if len(raw) <= STATUSTEXT_LEN:
        return [mav.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")  # a full last chunk is not terminated: an empty one ends the text
    return [mav.MAVLink_statustext_message(severity, c, chunk_id, i) for i, c in enumerate(chunks)]


# message id -> builder from a snapshot (REQUEST_MESSAGE and the periodic streams)
BUILDERS = {
    1: build_sys_status,
    105: build_highres_imu,
    31: build_attitude_quaternion,
    30: build_attitude,
    375: build_actuator_output_status,
    32: build_local_position_ned,
    245: build_extended_sys_state,
    36: build_servo_output_raw,
}
