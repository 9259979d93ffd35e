"""The 100 Hz controller step: (state estimate, operator input, distance field) -> attitude command.

One step, in order:

1. sanitise the operator input (clamp, reject non-finite);
2. filter the speed, eq. (2), and take the direction s = sign(v_f);
3. scan the path ahead in direction s for the closest obstacle, eq. (14);
4. the speed law (analytic eqs. 15-16, or the MPC) filters v_f; on top of it the supervisor
   applies the emergency stop under d_safe, a hard stop when an obstacle is found so late that the
   MAV cannot brake at a_stop before d_des (it appeared in the map late, e.g. outside the cameras'
   view), and a braking stop when the map is stale or the state estimate unhealthy;
5. time multiplier and reference, eqs. (3)-(6), stabilisation below the speed threshold;
6. PD + feedforward, eq. (9), turned into thrust, roll and pitch;
7. yaw, eqs. (10)-(13);
8. advance the progress index for step k+1.

The step never raises, sleeps or prints; what happened is in its :class:`Diagnostics`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .field import DistanceField
from .guidance import acceleration_to_attitude, pd_feedforward
from .laws import SpeedLaw, make_law
from .laws.base import FallbackKind, LawInput, Reason, SpeedDecision, Status
from .obstacles import PathScan, PathScanner
from .operator import OperatorInput, YawMode, sanitize
from .params import ControllerConfig
from .progress import advance, direction, filter_speed, path_tangent, reference, time_multiplier
from .state import AttitudeCommand, VehicleState
from .step_inputs import InputScreen, hover_command
from .trajectory import Trajectory, check_flyable
from .yaw import YawController

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Diagnostics:
    """What the step decided and why (logged, plotted and shown to the operator)."""

    time: float
    index: float  # progress index used at this step
    progress: float  # index / n, 0..1
    arc_length: float  # path length from the start to the reference, m
    operator_speed: float  # v_des after sanitising, m/s
    filtered_speed: float  # v_f after eq. (2), before the law, m/s
    speed: float  # v_f flown (after the law and supervisor), m/s
    mu: float  # eq. (3)
    direction: int  # s
    avoidance_active: bool
    emergency: bool
    status: Status
    reason: Reason
    detail: str  # the reason for a human, with its numbers
    law: str  # the law that decided this step
    fallback: bool
    fallback_kind: FallbackKind | None  # why the configured law handed the step to its fallback
    obstacle_ahead: bool
    mav_distance: float  # d_mav_obs, m (inf without obstacle ahead)
    clearance: float  # distance from the MAV to the closest obstacle in the map, m
    stopping_distance: float  # d_stop, eq. (15), m
    obstacle_index: float  # index of xi_obs (nan without obstacle ahead)
    yaw_reference: float  # psi_r, rad
    yaw_desired: float  # psi_des, rad
    yaw_flipped: bool
    yaw_mode: str
    reference_position: FloatArray
    reference_velocity: FloatArray
    input_clamped: bool
    input_rejected: bool
    map_age: float  # s
    solve_time: float  # s spent in an optimiser this step
    step_time: float  # s spent in this step


@dataclass(frozen=True)
class ControlOutput:
    command: AttitudeCommand
    diagnostics: Diagnostics


class Controller:
    """Assisted tele-operation along one reference trajectory.

    Args:
        trajectory: the reference T of eq. (1); its timestep must equal ``config.timestep`` and it
            must be flyable within the configuration's limits (:func:`~mpc_teleop.trajectory.check_flyable`).
        config: parameters (validated).
        law: the speed law; by default built from ``config.law``.
        initial_state: the MAV's state when tele-operation begins; its yaw is psi_des(0) of the
            absolute yaw mode (section II-C). Without it, the state of the first step is taken, so
            the first command never turns the MAV towards a yaw it never had.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        config: ControllerConfig | None = None,
        law: SpeedLaw | None = None,
        *,
        initial_state: VehicleState | None = None,
    ) -> None:
        self.config = config or ControllerConfig()
        check_flyable(trajectory, self.config)
        self.trajectory = trajectory
        self.law = law or make_law(self.config.law, self.config, trajectory)
        self.scanner = PathScanner(trajectory, self.config.avoidance, self.config.speed.max_speed)
        self.yaw = YawController(self.config.yaw, self.config.timestep)
        self.inputs = InputScreen(self.config.timestep)
        self.reset(initial_state)

    def reset(self, state: VehicleState | None = None, index: float = 0.0) -> None:
        """Start a tele-operation at ``index`` (0: the trajectory start, section II-A) from ``state``
        (None: the state of the next step is the initial one)."""
        self.index = float(np.clip(index, 0.0, self.trajectory.n))
        self.speed = 0.0
        self.direction = 1
        self._mu = 0.0
        self._hold: FloatArray | None = None
        self._late_stop = False
        self._late_stop_until = -math.inf
        self.law.reset()
        self.inputs.reset(state)
        start = self.inputs.last_state  # None unless ``state`` passed the input checks
        self._started = start is not None
        self.yaw.reset(start.yaw if start is not None else 0.0, YawMode.ABSOLUTE)

    def set_law(self, law: SpeedLaw) -> None:
        """Switch law mid-flight. Bumpless: the speed being flown carries over as the new law's
        previous speed and as the filter state of eq. (2)."""
        law.reset()
        self.law = law

    # ------------------------------------------------------------------------------------------
    def reanchor(self, position: FloatArray) -> float:
        """Move the progress index to the trajectory point closest to ``position`` (within 2 m of
        path around the current index), e.g. after a hold away from the reference; returns it."""
        self.index = self._project(np.asarray(position, dtype=float), self.index)
        return self.index

    def _late_stopping(self, scan: PathScan, path_speed: float, mav_speed: float, now: float) -> bool:
        """Whether this step is (still) a hard stop: it starts when an obstacle is found ahead while
        the MAV moves towards it faster than ``late_stop_speed`` and could not stop at a_stop before
        d_des (v^2 > 2 a_stop (d_mav_obs - d_des)); it lasts until the MAV is nearly at rest, and no
        longer than the stop should take (v / a_hard + 0.3 s: in gusts the speed may not settle)."""
        av = self.config.avoidance
        if self._late_stop:
            self._late_stop = mav_speed > _LATE_STOP_REST and now <= self._late_stop_until
            return self._late_stop
        if not scan.found or path_speed <= av.late_stop_speed:
            return False
        room = max(scan.mav_distance - av.desired_distance, 0.0)
        if path_speed**2 <= 2.0 * av.braking_acceleration * room:
            return False
        self._late_stop = True
        self._late_stop_until = now + path_speed / av.hard_braking_acceleration + _LATE_STOP_SLACK
        return True

    def _project(self, position: FloatArray, around: float) -> float:
        """Fractional index of the trajectory point closest to ``position`` within +-2 m of path."""
        tr = self.trajectory
        s0 = tr.arc_length_at(around)
        s = np.linspace(max(s0 - 2.0, 0.0), min(s0 + 2.0, tr.length), 81)
        idx = tr.index_at_arc_length(s)
        pts = np.array([tr.sample(i)[0] for i in idx])
        return float(idx[int(np.argmin(np.linalg.norm(pts - position, axis=1)))])

    def step(
        self,
        state: VehicleState,
        operator: OperatorInput,
        field: DistanceField,
        now: float | None = None,
    ) -> ControlOutput:
        """One control step at time ``now`` (default ``state.time``)."""
        t0 = time.perf_counter()
        cfg = self.config
        sp, av = cfg.speed, cfg.avoidance
        ts = cfg.timestep
        # the inputs checked at the boundary: what follows sees finite, well-shaped values only
        screened = self.inputs.screen(state, operator, field, now)
        state, operator, field, now = screened.state, screened.operator, screened.field, screened.now
        if not self._started and screened.state_fault is None:
            # psi_des(0) = psi_c(0) when tele-operation begins (section II-C)
            self.yaw.reset(state.yaw, YawMode.ABSOLUTE)
            self._started = True
        clean = sanitize(operator, sp.max_speed, sp.max_yaw_rate)
        op = clean.value
        position = np.asarray(state.position, dtype=float)
        velocity = np.asarray(state.velocity, dtype=float)
        vc = math.sqrt(float(velocity @ velocity))

        vf = filter_speed(self.speed, op.speed, sp.filter_alpha)  # eq. (2)
        s = direction(vf if abs(vf) > 1e-9 else op.speed, self.direction)
        index = self.index
        try:
            scan = self.scanner.scan(index, s, field, position)
        except Exception as exc:  # a broken map must not break the loop: treat as no map
            scan = _blind_scan(s, index, repr(exc))
        ref_now = self.trajectory.sample(index)
        tangent = path_tangent(ref_now[1])
        lag = float(s * tangent @ (ref_now[0] - position))
        path_speed = float(s * tangent @ velocity)
        law_in = LawInput(
            time=now,
            filtered_speed=vf,
            direction=s,
            mav_speed=vc,
            mav_path_speed=path_speed,
            index=index,
            scan=scan,
            previous_speed=self.speed,
            mav_position=position,
            tracking_lag=lag,
        )
        try:
            decision = self.law.step(law_in)
            if not math.isfinite(decision.speed):
                raise FloatingPointError("law returned a non-finite speed")
        except Exception as exc:  # the step never raises: stop as the analytic law would
            decision = _brake_to_rest(
                self.speed, av.braking_acceleration, ts, Status.LAW_FAILED_STOP, Reason.LAW_ERROR, repr(exc)
            )

        map_age = screened.map_age
        emergency = bool(scan.found and scan.mav_distance < av.safety_distance)
        late = not emergency and self._late_stopping(scan, path_speed, vc, now)
        if late or emergency:
            detail = (
                f"obstacle found {scan.mav_distance:.2f} m ahead at {path_speed:.2f} m/s, inside the braking "
                f"distance: hard stop at {av.hard_braking_acceleration} m/s^2"
                if late
                else f"obstacle {scan.mav_distance:.2f} m ahead, under d_safe {av.safety_distance} m"
            )
            decision = dataclasses.replace(
                decision,
                speed=0.0,
                acceleration=None,
                avoidance_active=True,
                status=Status.LATE_OBSTACLE_STOP if late else Status.EMERGENCY,
                reason=Reason.LATE_OBSTACLE if late else Reason.WITHIN_SAFETY,
                detail=detail,
            )
        elif map_age > av.max_map_age or not state.healthy or scan.status_blind:
            if map_age > av.max_map_age:
                status, reason, detail = (
                    Status.STALE_MAP_STOP,
                    Reason.MAP_TOO_OLD,
                    screened.map_fault or f"map is {map_age:.1f} s old",
                )
            elif not state.healthy:
                status, reason, detail = (
                    Status.ESTIMATE_LOST_STOP,
                    Reason.ESTIMATE_LOST,
                    screened.state_fault or "state estimate lost",
                )
            else:
                status, reason, detail = Status.STALE_MAP_STOP, Reason.MAP_UNREADABLE, scan.reason_blind
            stop = _brake_to_rest(self.speed, av.braking_acceleration, ts, status, reason, detail)
            decision = dataclasses.replace(
                decision,
                speed=stop.speed,
                acceleration=stop.acceleration,
                avoidance_active=True,
                stopping_distance=stop.stopping_distance,
                status=status,
                reason=reason,
                detail=detail,
            )

        # eqs. (3)-(6)
        speed = float(np.clip(decision.speed, -sp.max_speed, sp.max_speed))
        mu = time_multiplier(speed, sp.reference_speed)
        if decision.acceleration is not None and decision.status not in _BRAKE_TO_REST:
            dmu = decision.acceleration / sp.reference_speed
        else:
            dmu = (mu - self._mu) / ts
        stabilizing = abs(speed) < sp.stabilize_below
        if emergency:
            if self._hold is None:
                self.index = index = self._project(position, index)
                self._hold = position.copy()
            ref = reference(self.trajectory, index, 0.0, 0.0, stabilizing=True)
            ref_pos, ref_vel, ref_acc = self._hold, ref.velocity, ref.acceleration
            speed = mu = 0.0
        elif late:
            # decelerate along the horizontal velocity at the hard-braking rate (the reference is
            # the MAV's own horizontal state, so only the feedforward acts there; height is held),
            # the index following the MAV
            self._hold = None
            self.index = index = self._project(position, index)
            ref = reference(self.trajectory, index, 0.0, 0.0, stabilizing=True)
            ref_pos = np.array([position[0], position[1], ref.position[2]])
            ref_vel = np.array([velocity[0], velocity[1], 0.0])
            ref_acc = -av.hard_braking_acceleration * ref_vel / max(float(np.linalg.norm(ref_vel)), 1e-9)
            speed = mu = 0.0
        else:
            self._hold = None
            ref = reference(self.trajectory, index, mu, dmu, stabilizing=stabilizing, sample=ref_now)
            ref_pos, ref_vel, ref_acc = ref.position, ref.velocity, ref.acceleration

        # eq. (9) and the attitude it needs
        u = pd_feedforward(ref_pos, ref_vel, ref_acc, position, velocity, cfg.guidance)
        thrust, roll, pitch = acceleration_to_attitude(u, state.yaw, cfg.vehicle, cfg.guidance)

        # eqs. (10)-(13)
        yaw = self.yaw.step(self.trajectory, index, s, op.yaw_rate, op.yaw_mode, state.yaw, vc)

        # state for step k+1
        self.speed = speed
        self._mu = mu
        self.direction = s
        if not emergency and not stabilizing:
            self.index = advance(index, mu, self.trajectory.n)
        command = AttitudeCommand(thrust=thrust, roll=roll, pitch=pitch, yaw_rate=yaw.rate, acceleration=u)
        if screened.state_fault:
            command = hover_command(cfg.vehicle)
        diag = Diagnostics(
            time=now,
            index=index,
            progress=index / self.trajectory.n,
            arc_length=self.trajectory.arc_length_at(index),
            operator_speed=op.speed,
            filtered_speed=vf,
            speed=speed,
            mu=mu,
            direction=s,
            avoidance_active=decision.avoidance_active,
            emergency=emergency or late,
            status=decision.status,
            reason=decision.reason,
            detail=decision.detail,
            law=decision.law,
            fallback=decision.fallback,
            fallback_kind=decision.fallback_kind,
            obstacle_ahead=scan.found,
            mav_distance=scan.mav_distance,
            clearance=scan.clearance,
            stopping_distance=decision.stopping_distance,
            obstacle_index=scan.index,
            yaw_reference=yaw.reference,
            yaw_desired=yaw.desired,
            yaw_flipped=yaw.flipped,
            yaw_mode=op.yaw_mode.value,
            reference_position=np.array(ref_pos),
            reference_velocity=ref.velocity,
            input_clamped=clean.clamped,
            input_rejected=clean.rejected or screened.operator_rejected,
            map_age=map_age,
            solve_time=decision.solve_time,
            step_time=time.perf_counter() - t0,
        )
        return ControlOutput(command, diag)


_LATE_STOP_REST = 0.1  # m/s: a hard stop ends when the MAV is this slow
_LATE_STOP_SLACK = 0.3  # s: or this long after it should have come to rest


_BRAKE_TO_REST = frozenset(
    {Status.STALE_MAP_STOP, Status.ESTIMATE_LOST_STOP, Status.LAW_FAILED_STOP}
)  # the speed ramps down at a_stop; the reference acceleration is the ramp's own


def _brake_to_rest(
    previous: float, braking_acceleration: float, timestep: float, status: Status, reason: Reason, detail: str
) -> SpeedDecision:
    """Ramp the speed to zero at the braking acceleration."""
    mag = max(abs(previous) - braking_acceleration * timestep, 0.0)
    return SpeedDecision(
        math.copysign(mag, previous),
        -math.copysign(braking_acceleration, previous) if mag > 0 else 0.0,
        True,
        float("nan"),
        status,
        reason,
        detail,
        "supervisor",
    )


def _blind_scan(s: int, index: float, why: str) -> PathScan:
    scan = PathScan(
        found=False,
        direction=s,
        index=float("nan"),
        path_distance=float("inf"),
        obstacle=np.full(3, np.nan),
        mav_distance=float("inf"),
        clearance=float("nan"),
        free_index=index,
        status_blind=True,
        reason_blind=f"distance field failed: {why}",
    )
    return scan
