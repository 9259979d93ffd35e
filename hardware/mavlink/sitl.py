"""A PX4-style simulated autopilot: the simulator's plant behind real MAVLink on UDP.

It speaks like a PX4 flight controller on two links: the onboard link (the companion computer's
``mpc-teleop fly``, PX4's port 14540) and the ground-station link (PX4's port 14550). It sends
HEARTBEAT (1 Hz, PX4 autopilot, custom modes), ATTITUDE_QUATERNION (default 100 Hz),
LOCAL_POSITION_NED (default 50 Hz), EXTENDED_SYS_STATE (landed state, 2 Hz); it accepts arming
(MAV_CMD_COMPONENT_ARM_DISARM), modes (MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND), SET_ATTITUDE_TARGET
(type_mask 3: attitude, yaw rate feed-forward, normalised thrust) in OFFBOARD, which it only enters
after setpoints have streamed, MAV_CMD_SET_MESSAGE_INTERVAL and MAV_CMD_INJECT_FAILURE (to cut the
position telemetry or every output, for the failsafe tests). MANUAL_CONTROL and STATUSTEXT are
forwarded between the two links, as a MAVLink router would.

Offboard loss: with no setpoint for ``offboard_loss_timeout`` (PX4 COM_OF_LOSS_T, 1 s) in OFFBOARD it
switches to position hold (COM_OBL_RC_ACT's default) or lands. Its own hold and land use the truth
and the project's PD guidance. The floor stops the vehicle; landed with low thrust it stays put.

Lockstep (off by default): the plant advances one control step per setpoint received, and free-runs
in real time when none arrives for ``lockstep_timeout``, so a test can fly a mission faster than
real time with exactly one command per step.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpc_teleop.guidance import acceleration_to_attitude, pd_feedforward
from mpc_teleop.params import GuidanceParams, VehicleParams
from mpc_teleop.state import AttitudeCommand, wrap_angle

from ..sim.plant import PlantParams, QuadrotorPlant
from ..sim.world import World
from . import messages as m
from .connection import Link
from .errors import ParamError
from .frames import controller_quaternion, convert, mavlink_attitude, yaw_rate_from_body_rate
from .sensor_stream import SensorStream

ACK_ACCEPTED, ACK_DENIED, ACK_UNSUPPORTED, ACK_FAILED = 0, 2, 3, 4


@dataclass(frozen=True)
class SitlParams:
    """The simulated autopilot.

    Attributes:
        timestep: plant step, s.
        hover_thrust: normalised thrust that holds the vehicle (PX4 MPC_THR_HOVER), 0..1.
        attitude_hz, position_hz: ATTITUDE_QUATERNION and LOCAL_POSITION_NED rates, Hz.
        offboard_loss_timeout: PX4 COM_OF_LOSS_T, s.
        offboard_loss_action: "hold" or "land".
        offboard_stream_window: setpoints must have arrived within this before OFFBOARD is accepted, s.
        land_speed: descent speed of its own landing, m/s.
        lockstep: step once per setpoint (see the module docstring).
        lockstep_timeout: free-run after this long without a setpoint in lockstep, wall s.
        collision_radius: the centre this close to a surface counts as a collision, m.
    """

    timestep: float = 0.01
    hover_thrust: float = 0.5
    attitude_hz: float = 100.0
    position_hz: float = 50.0
    offboard_loss_timeout: float = 1.0
    offboard_loss_action: str = "hold"
    offboard_stream_window: float = 0.5
    land_speed: float = 0.7
    lockstep: bool = False
    lockstep_timeout: float = 0.1
    collision_radius: float = 0.3
    plant: PlantParams = field(default_factory=PlantParams)

    def __post_init__(self) -> None:
        if not 0.0 < self.hover_thrust < 1.0:
            raise ParamError(f"SitlParams.hover_thrust = {self.hover_thrust}: allowed range is (0, 1)")
        for name in ("timestep", "attitude_hz", "position_hz", "offboard_loss_timeout", "land_speed"):
            if not getattr(self, name) > 0:
                raise ParamError(f"SitlParams.{name} = {getattr(self, name)}: must be positive")
        if self.offboard_loss_action not in ("hold", "land"):
            raise ParamError(
                f"SitlParams.offboard_loss_action = {self.offboard_loss_action!r}: 'hold' or 'land'"
            )


class SimulatedAutopilot:
    """The plant, a PX4-like mode logic and its MAVLink links.

    Args:
        world: obstacles (collisions and clearance are measured against its exact geometry).
        start: spawn position, ENU, m (above ``ground``: spawned in the air, holding position).
        yaw: spawn yaw, ENU, rad.
        onboard: the link to the companion computer.
        gcs: the link to the ground station, or None.
        params: see :class:`SitlParams`.
        seed: seed of the plant's random draws.
        ground: height of the floor, m.
        sensors: the simulated IMU, telemeter and camera to publish
            (:class:`~hardware.mavlink.sensor_stream.SensorStream`); with an IMU, it also sends
            ATTITUDE_QUATERNION (the IMU's attitude estimate) in place of the plant's attitude.
    """

    def __init__(
        self,
        world: World,
        start: Any,
        yaw: float,
        onboard: Link,
        gcs: Link | None = None,
        params: SitlParams | None = None,
        seed: int = 0,
        ground: float = 0.0,
        sensors: SensorStream | None = None,
    ) -> None:
        self.p = params or SitlParams()
        self.sensors = sensors
        self.world = world
        self._obstacles = world.without("floor")  # the floor is landed on, not collided with
        self.plant = QuadrotorPlant(self.p.plant, np.asarray(start, dtype=float), yaw, seed=seed)
        self.ground = float(ground)
        self.onboard = onboard
        self.gcs = gcs
        self.mode = m.px4_custom_mode("POSCTL")
        self.armed = False
        self.landed = bool(self.plant.position[2] <= self.ground + 0.01)
        self.time = 0.0
        self.setpoint: AttitudeCommand | None = None
        self.setpoint_time = -math.inf
        self.setpoint_wall = -math.inf
        self.hold_target: np.ndarray | None = None
        self.position_off = False
        self.output_off = False
        self.rates = {31: self.p.attitude_hz, 32: self.p.position_hz}
        self._next = {"hb": 0.0, 31: 0.0, 32: 0.0, "ext": 0.0, "gcs": 0.0}
        self.flew = False
        self.stop = False
        self.events: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {"setpoints": 0, "odometry_in": 0, "vision_in": 0}
        self.rows: list[tuple[float, ...]] = []
        self.guidance = GuidanceParams()
        self.vehicle = VehicleParams(mass=self.p.plant.mass, gravity=self.p.plant.gravity, max_thrust=40.0)

    # -- modes ---------------------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return m.mode_name(m.Autopilot.PX4, self.mode)

    def _log(self, text: str) -> None:
        self.events.append({"t": round(self.time, 3), "event": text})
        self._statustext(text)

    def _statustext(self, text: str, severity: int = 6) -> None:
        for link in (self.onboard, self.gcs):
            if link is not None and not self.output_off:
                link.send(lambda mav: mav.statustext_encode(severity, text[:50].encode()))

    def _set_mode(self, custom: int, why: str) -> None:
        if custom != self.mode:
            before = self.mode_name
            self.mode = custom
            if self.mode_name in ("AUTO.LOITER", "POSCTL"):
                self.hold_target = self.plant.position.copy()
            self._log(f"mode {before} -> {self.mode_name} ({why})")

    # -- inputs --------------------------------------------------------------------------------
    def _ack(self, link: Link, command: int, result: int) -> None:
        if not self.output_off:
            link.send(lambda mav: mav.command_ack_encode(command, result))

    def _command(self, link: Link, msg: Any) -> None:
        c = int(msg.command)
        if msg.target_system not in (0, link.mav.srcSystem):
            link.counters.unexpected += 1
            return
        if c == m.CMD_ARM_DISARM:
            if msg.param1 >= 0.5:
                self.armed = True
                self._log("armed")
                self._ack(link, c, ACK_ACCEPTED)
            elif self.landed or int(msg.param2) == 21196:
                self.armed = False
                self._log("disarmed")
                self._ack(link, c, ACK_ACCEPTED)
            else:
                self._ack(link, c, ACK_DENIED)
        elif c == m.CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if main == 6 and self.wall() - self.setpoint_wall > self.p.offboard_stream_window:
                self._log("offboard refused: no setpoint stream")
                self._ack(link, c, ACK_DENIED)
            elif main in m.PX4_MAIN:
                self._set_mode((main << 16) | (sub << 24), "commanded")
                self._ack(link, c, ACK_ACCEPTED)
            else:
                self._ack(link, c, ACK_UNSUPPORTED)
        elif c == m.CMD_NAV_LAND:
            self._set_mode(m.px4_custom_mode("AUTO", "LAND"), "land command")
            self._ack(link, c, ACK_ACCEPTED)
        elif c == m.CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(msg.param1), float(msg.param2)
            if mid in self.rates and us > 0:
                self.rates[mid] = 1e6 / us
            self._ack(link, c, ACK_ACCEPTED)
        elif c == m.CMD_INJECT_FAILURE:
            unit, kind = int(msg.param1), int(msg.param2)
            off = kind == m.FAILURE_TYPE_OFF
            if unit == m.FAILURE_UNIT_SENSOR_VIO:
                self._ack(link, c, ACK_ACCEPTED)
                self.position_off = off
                self._log(f"failure injected: position telemetry {'off' if off else 'on'}")
            elif unit == m.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
                self._ack(link, c, ACK_ACCEPTED)
                self.events.append(
                    {"t": self.time, "event": f"failure injected: all output {'off' if off else 'on'}"}
                )
                self.output_off = off
            else:
                self._ack(link, c, ACK_UNSUPPORTED)
        else:
            self._ack(link, c, ACK_UNSUPPORTED)

    def _attitude_target(self, link: Link, msg: Any) -> bool:
        q = list(msg.q)
        mask = int(msg.type_mask)
        ok = all(math.isfinite(x) for x in [*q, msg.thrust, msg.body_yaw_rate])
        ok = ok and 0.9 < math.sqrt(sum(x * x for x in q)) < 1.1 and 0.0 <= msg.thrust <= 1.0
        ok = ok and not mask & m.IGNORE_ATTITUDE and not mask & m.IGNORE_THRUST
        if not ok:
            link.counters.invalid += 1
            return False
        roll, pitch, yaw_q = mavlink_attitude(q)
        rate = 2.0 * float(wrap_angle(yaw_q - self.plant.yaw))  # the attitude loop's yaw error term
        if not mask & m.IGNORE_YAW_RATE:
            rate = yaw_rate_from_body_rate(msg.body_yaw_rate, q) + 1.0 * float(
                wrap_angle(yaw_q - self.plant.yaw)
            )
        thrust = msg.thrust / self.p.hover_thrust * self.p.plant.mass * self.p.plant.gravity
        self.setpoint = AttitudeCommand(thrust, roll, pitch, rate)
        self.setpoint_time = self.time
        self.setpoint_wall = self.wall()
        self.counts["setpoints"] += 1
        return True

    def handle(self, link: Link, msg: Any) -> bool:
        """Act on one message; True if it is a setpoint (a lockstep step)."""
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            if msg.target_system not in (0, link.mav.srcSystem):
                link.counters.unexpected += 1
                return False
            return self._attitude_target(link, msg)
        if kind == "COMMAND_LONG":
            self._command(link, msg)
        elif kind == "HEARTBEAT":
            pass
        elif kind in ("MANUAL_CONTROL", "STATUSTEXT"):
            other = self.onboard if link is self.gcs else self.gcs
            if other is not None:
                other.send(lambda _mav: msg)
        elif kind == "ODOMETRY":
            self.counts["odometry_in"] += 1
        elif kind == "VISION_POSITION_ESTIMATE":
            self.counts["vision_in"] += 1
        else:
            link.counters.unexpected += 1
        return False

    # -- the vehicle ---------------------------------------------------------------------------
    def _own_control(self, target: np.ndarray, vz: float = 0.0) -> AttitudeCommand:
        p = self.plant
        u = pd_feedforward(
            target, np.array([0.0, 0.0, vz]), np.zeros(3), p.position, p.velocity, self.guidance
        )
        thrust, roll, pitch = acceleration_to_attitude(u, p.yaw, self.vehicle, self.guidance)
        return AttitudeCommand(thrust, roll, pitch, 0.0)

    def _command_now(self) -> AttitudeCommand | None:
        name = self.mode_name
        if not self.armed:
            return None
        if name == "OFFBOARD":
            if self.time - self.setpoint_time > self.p.offboard_loss_timeout:
                if self.p.offboard_loss_action == "land":
                    self._set_mode(m.px4_custom_mode("AUTO", "LAND"), "offboard setpoints lost")
                else:
                    self._set_mode(m.px4_custom_mode("AUTO", "LOITER"), "offboard setpoints lost")
                return self._command_now()
            return self.setpoint
        if name == "AUTO.LAND":
            target = self.plant.position.copy()
            target[2] = self.plant.position[2] - self.p.land_speed * 0.5
            return self._own_control(target, -self.p.land_speed)
        if self.landed:
            return None
        if self.hold_target is None:
            self.hold_target = self.plant.position.copy()
        return self._own_control(self.hold_target)

    def step(self) -> None:
        """One plant step with the command of the current mode, then the floor."""
        ts = self.p.timestep
        cmd = self._command_now()
        p = self.plant
        weight = p.p.mass * p.p.gravity
        if cmd is None or (self.landed and cmd.thrust <= weight):
            p.velocity[:] = 0.0
            p.roll = p.pitch = p.roll_rate = p.pitch_rate = p.yaw_rate = 0.0
            p.time += ts
            if self.landed and self.armed and self.mode_name == "AUTO.LAND":
                self.armed = False
                self._log("landed, disarmed")
        else:
            p.step(cmd, ts)
            if p.position[2] <= self.ground:
                p.position[2] = self.ground
                if p.velocity[2] <= 0:
                    p.velocity[:] = 0.0
                    if not self.landed:
                        self.landed = True
                        self._log("touchdown")
            elif self.landed and p.position[2] > self.ground + 0.05:
                self.landed = False
                self.flew = True
                self._log("airborne")
        self.time = round(self.time + ts, 9)
        clear = float(self._obstacles.signed_distance(p.position[None, :])[0])
        self.rows.append(
            (
                self.time,
                *p.position,
                *p.velocity,
                p.yaw,
                clear,
                float(self.armed),
                float(self.mode_name == "OFFBOARD"),
            )
        )

    # -- telemetry -----------------------------------------------------------------------------
    def _due(self, key: Any, rate: float) -> bool:
        if self.time + 1e-9 >= self._next[key]:
            self._next[key] = max(self._next[key] + 1.0 / rate, self.time)
            return True
        return False

    def telemetry(self) -> None:
        if self.output_off:
            return
        p = self.plant
        t_ms = int(round(self.time * 1000))
        links = [x for x in (self.onboard, self.gcs) if x is not None]
        if self._due("hb", 1.0):
            base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            state = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
            for link in links:
                link.send(
                    lambda mav: mav.heartbeat_encode(
                        m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, self.mode, state
                    )
                )
        # position first: the attitude sample is the onboard runner's lockstep tick
        if not self.position_off and self._due(32, self.rates[32]):
            pos, _ = convert(vector=p.position)
            vel, _ = convert(vector=p.velocity)
            self.onboard.send(lambda mav: mav.local_position_ned_encode(t_ms, *pos, *vel))
        if self.sensors is not None:
            self.sensors.publish(p, self.time, self.onboard)
        q = controller_quaternion(p.roll, p.pitch, p.yaw)
        if (self.sensors is None or not self.sensors.attitude) and self._due(31, self.rates[31]):
            self.onboard.send(lambda mav: mav.attitude_quaternion_encode(t_ms, *q, 0.0, 0.0, -p.yaw_rate))
        if self._due("ext", 2.0):
            landed = m.MAV_LANDED_STATE_ON_GROUND if self.landed else m.MAV_LANDED_STATE_IN_AIR
            for link in links:
                link.send(lambda mav: mav.extended_sys_state_encode(0, landed))
        if self.gcs is not None and self._due("gcs", 10.0):
            pos, _ = convert(vector=p.position)
            vel, _ = convert(vector=p.velocity)
            self.gcs.send(lambda mav: mav.local_position_ned_encode(t_ms, *pos, *vel))

    # -- the loop ------------------------------------------------------------------------------
    def wall(self) -> float:
        return time.monotonic()

    def _drain(self, timeout: float) -> int:
        """Handle what arrived on both links (waiting up to ``timeout`` on the onboard link)."""
        setpoints = 0
        for msg in self.onboard.poll(timeout):
            setpoints += self.handle(self.onboard, msg)
        if self.gcs is not None:
            for msg in self.gcs.poll(0.0):
                setpoints += self.handle(self.gcs, msg)
        return setpoints

    def run(self, duration: float | None = None, exit_after_landing: bool = False) -> None:
        """Fly until ``stop`` is set, ``duration`` (simulated s) passes, or after landing."""
        ts = self.p.timestep
        next_tick = self.wall()
        last_step_wall = self.wall()
        self.telemetry()
        while not self.stop:
            if duration is not None and self.time >= duration:
                break
            if exit_after_landing and self.flew and self.landed and not self.armed:
                break
            if self.p.lockstep:
                got = self._drain(self.p.lockstep_timeout / 4)
                if got or self.wall() - last_step_wall > self.p.lockstep_timeout:
                    self.step()
                    self.telemetry()
                    last_step_wall = self.wall()
            else:
                self._drain(max(next_tick - self.wall(), 0.0))
                now = self.wall()
                if now >= next_tick:
                    self.step()
                    self.telemetry()
                    next_tick += ts
                    if now - next_tick > 0.5:  # fell far behind (a stalled machine): do not race
                        next_tick = now + ts

    def summary(self) -> dict[str, Any]:
        """Truth of the flight: clearance, collisions, breaches (against ``safety_distance``)."""
        arr = np.asarray(self.rows) if self.rows else np.zeros((0, 11))
        clear = arr[:, 8] if len(arr) else np.zeros(0)
        airborne = arr[:, 3] > self.ground + 0.2 if len(arr) else np.zeros(0, bool)
        hit = clear < self.p.collision_radius
        collisions = int(np.sum(np.diff(np.concatenate([[0], hit.astype(int)])) == 1))
        return {
            "duration_s": float(self.time),
            "min_obstacle_distance_m": float(np.min(clear[airborne])) if np.any(airborne) else math.inf,
            "collisions": collisions,
            "final_position": self.plant.position.tolist(),
            "mode": self.mode_name,
            "armed": self.armed,
            "landed": self.landed,
            "counts": self.counts,
            "onboard_link": self.onboard.counters.as_dict(),
            "gcs_link": self.gcs.counters.as_dict() if self.gcs else None,
            "events": self.events,
        }

    def write(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "sitl_summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        with (out / "sitl_series.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t", "x", "y", "z", "vx", "vy", "vz", "yaw", "clearance", "armed", "offboard"])
            for row in self.rows:
                w.writerow([f"{x:.6g}" for x in row])
