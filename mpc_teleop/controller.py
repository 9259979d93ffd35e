"""The 100 Hz controller step: (state estimate, operator input, distance field) -> attitude command.

One step, in order:

1. sanitise the operator input (clamp, reject non-finite);
2. filter the speed, eq. (2), and take the direction s = sign(v_f);
3. scan the path ahead in direction s for the closest obstacle, eq. (14);
4. the speed law (analytic eqs. 15-16, or the MPC) filters v_f; on top of it the supervisor
   (:mod:`mpc_teleop.supervisor`, a state machine) decides the step's status: the law's own, the
   emergency under d_safe, a hard stop when an obstacle that just entered the map is too close to
   brake at a_stop before d_des, or a braking stop when the map is stale, the state estimate
   unhealthy or the law failed;
5. time multiplier and reference, eqs. (3)-(6), stabilisation below the speed threshold; when
   holding or in an emergency the reference is a path point out of d_des, behind the obstacle;
6. PD + feedforward, eq. (9), with the estimated external force fed forward
   (:class:`~mpc_teleop.guidance.DisturbanceObserver`), turned into thrust, roll and pitch;
7. yaw, eqs. (10)-(13);
8. advance the progress index for step k+1.

The step never raises, sleeps or prints; what happened is in its :class:`Diagnostics`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .field import DistanceField
from .guidance import (
    DisturbanceObserver,
    acceleration_to_attitude,
    hover_disturbance,
    is_saturated,
    pd_feedforward3,
)
from .laws import SpeedLaw, make_law
from .laws.base import FallbackKind, LawInput, Reason, SpeedDecision, Status
from .obstacles import PathScan, PathScanner, ellipsoid_weights
from .operator import OperatorInput, YawMode, sanitize
from .params import ControllerConfig
from .progress import advance, direction, filter_speed, reference, time_multiplier
from .records import fast_frozen
from .state import AttitudeCommand, VehicleState
from .step_inputs import InputScreen, hover_command
from .supervisor import LAW_STATES, Observation, ObstacleMemory, Supervisor
from .trajectory import Trajectory, check_flyable
from .yaw import YawController

FloatArray = NDArray[np.float64]


@fast_frozen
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
    reaction_delay: float  # map age + estimate delay + command latency, added to d_stop, s
    obstacle_age: float  # how long the obstacle ahead has been in the map, s (inf without one)
    disturbance: FloatArray  # estimated external acceleration fed forward in eq. (9), m/s^2
    solve_time: float  # s spent in an optimiser this step
    step_time: float  # s spent in this step


@fast_frozen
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

    Attributes:
        supervisor: the state machine deciding each step's status (its ``events`` are the record).
        command_latency: controller-to-vehicle latency, s; a runner that measures it sets it with
            :meth:`set_command_latency` (default ``AvoidanceParams.command_latency``).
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
        av = self.config.avoidance
        self._ellipsoid_weights = ellipsoid_weights(av.desired_distance, av.vertical_ratio)
        self.yaw = YawController(self.config.yaw, self.config.timestep)
        self.inputs = InputScreen(self.config.timestep)
        self.supervisor = Supervisor(self.config.avoidance)
        self.memory = ObstacleMemory()
        self.disturbance = DisturbanceObserver(
            self.config.guidance, self.config.vehicle.drag, self.config.timestep
        )
        self.set_command_latency(self.config.avoidance.command_latency)
        self.reset(initial_state)

    def reset(self, state: VehicleState | None = None, index: float = 0.0) -> None:
        """Start a tele-operation at ``index`` (0: the trajectory start, section II-A) from ``state``
        (None: the state of the next step is the initial one)."""
        self.index = float(np.clip(index, 0.0, self.trajectory.n))
        self.speed = 0.0
        self.direction = 1
        self._mu = 0.0
        self._hold_index: float | None = None
        self._hold_point: FloatArray | None = None
        self._hold_direction: int | None = None  # the direction of travel when the hold began
        self._retreat_memo: tuple[tuple[object, ...], float] | None = None  # the last hold point found
        self.scanner.reset()
        self.law.reset()
        self.supervisor.reset()
        self.memory.reset()
        self.disturbance.reset()
        self.inputs.reset(state)
        start = self.inputs.last_state  # None unless ``state`` passed the input checks
        self._started = False
        if start is not None:
            self._start(start)

    def _start(self, state: VehicleState) -> None:
        """Tele-operation begins from ``state``: psi_des(0) = psi_c(0) (section II-C), and the
        external force is what the hovering MAV's attitude holds against."""
        self._started = True
        self.yaw.reset(state.yaw, YawMode.ABSOLUTE)
        v = self.config.vehicle
        self.disturbance.reset(
            hover_disturbance(state.roll, state.pitch, state.yaw, state.velocity, v.gravity, v.drag)
        )

    def set_law(self, law: SpeedLaw) -> None:
        """Switch law mid-flight. Bumpless: the speed being flown carries over as the new law's
        previous speed and as the filter state of eq. (2)."""
        law.reset()
        self.law = law

    def set_command_latency(self, latency: float) -> None:
        """The measured controller-to-vehicle latency, s: it lengthens the stopping distance and
        pairs the disturbance observer's commands with the velocities they caused."""
        self.command_latency = float(min(max(latency, 0.0), 1.0)) if math.isfinite(latency) else 0.0
        self.disturbance.set_latency(self.command_latency)

    # ------------------------------------------------------------------------------------------
    def reanchor(self, position: FloatArray) -> float:
        """Move the progress index to the trajectory point closest to ``position`` (within 2 m of
        path around the current index), e.g. after a hold away from the reference; returns it."""
        self.index = self._project(np.asarray(position, dtype=float), self.index)
        return self.index

    def _project(self, position: FloatArray, around: float) -> float:
        """Fractional index of the trajectory point closest to ``position`` within +-2 m of path."""
        tr = self.trajectory
        s0 = tr.arc_length_at(around)
        s = np.linspace(max(s0 - 2.0, 0.0), min(s0 + 2.0, tr.length), 81)
        idx = tr.index_at_arc_length(s)
        pts = np.array([tr.sample(i)[0] for i in idx])
        return float(idx[int(np.argmin(np.linalg.norm(pts - position, axis=1)))])

    def _retreat(self, index: float, s: int, field: DistanceField, obstacle: FloatArray) -> float:
        """The path point at or behind ``index`` (direction -s) where eq. (14) stops holding: the
        hold point out of d_des, away from the obstacle. The search goes back at most d_des + the
        lookahead margin of path, and stops where going further back would come nearer the
        obstacle point ``obstacle`` again (a path that bends round it); it then keeps the best point
        reached."""
        # the answer depends on the path, the index, the direction, the obstacle point and the
        # field only: while a hold stands still on a field of the same version it is the last one
        version = getattr(field, "version", None)  # a duck-typed field may have none
        key = (getattr(field, "inner", field), version, index, s, tuple(obstacle.tolist()))
        last = self._retreat_memo
        if version is not None and last is not None and _same_key(last[0], key):
            return last[1]
        av = self.config.avoidance
        _, idx, pos = self.scanner.points_ahead(index, -s, length=av.desired_distance + av.lookahead_margin)
        try:
            _, nearest = field.query(pos)
        except Exception:  # an unreadable map: stay where the reference is
            return index
        back = self._retreat_point(idx, pos, nearest, obstacle)
        self._retreat_memo = (key, back) if version is not None else None
        return back

    def _retreat_point(
        self, idx: FloatArray, pos: FloatArray, nearest: FloatArray, obstacle: FloatArray
    ) -> float:
        """:meth:`_retreat`'s choice among the path points ``pos`` behind (indices ``idx``), given the
        field's nearest obstacle points there."""
        # ellipsoid_norm_sq of eq. (14) with the weights computed once; the searches below on plain
        # floats (the same comparisons and differences as np.diff, np.flatnonzero and np.argmax)
        weights = self._ellipsoid_weights
        h = nearest - pos
        h *= h
        norm = h @ weights
        if math.isnan(float(norm.sum())):  # a non-finite offset is never inside
            norm[np.isnan(norm)] = np.inf
        m = norm.tolist()
        if _all_finite3(obstacle):
            a = obstacle - pos
            a *= a
            away_sq = a @ weights
            if math.isnan(float(away_sq.sum())):
                away_sq[np.isnan(away_sq)] = np.inf
            away = away_sq.tolist()
            for j in range(len(away) - 1):
                if away[j + 1] - away[j] < -1e-9:  # beyond this point the path turns back towards the obstacle
                    m = m[: j + 1]
                    break
        for k, mk in enumerate(m):
            if mk > 1.0:  # the first point out of d_des
                return float(idx[k])
        return float(idx[max(range(len(m)), key=m.__getitem__)])  # the farthest out (the first of them)

    def _retreat_clearance(self) -> float:
        """Where a reference too near the mapped obstacle is moved out to: d_safe + the emergency
        release margin + the retreat margin, m. Beyond the release, so that a MAV drawn out of
        d_safe leaves the emergency and rests clear of it; and far enough beyond the MAV itself
        that K_p times the offset outweighs what the disturbance observer has not learned yet
        (a gust that has just risen) and the map's error at close range."""
        av = self.config.avoidance
        return av.safety_distance + av.emergency_release_margin + av.retreat_margin

    def _outside_safety(self, ref_pos: FloatArray, field: DistanceField) -> FloatArray:
        """``ref_pos`` moved out to :meth:`_retreat_clearance` from the closest mapped obstacle,
        along the direction away from it (a few projection steps: a corner may need more than
        one), when it lies closer than that; otherwise ``ref_pos`` itself. The step calls it only
        when the MAV's clearance less its distance to the reference (a lower bound of the
        reference's clearance) does not clear that target."""
        target = self._retreat_clearance()
        p = np.array(ref_pos, dtype=float)
        for _ in range(_PUSH_OUT_STEPS):
            try:
                dist, nearest = field.query(p[None, :])
            except Exception:  # an unreadable map: the stops handle it, the reference stays
                return p
            d = float(dist[0])
            away = p - nearest[0]
            norm = float(np.linalg.norm(away))
            if not math.isfinite(d) or d >= target - 1e-3 or not math.isfinite(norm) or norm < 1e-6:
                break
            p = p + (target - d) * away / norm
        return p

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
            self._start(state)
        clean = sanitize(operator, sp.max_speed, sp.max_yaw_rate)
        op = clean.value
        position = np.asarray(state.position, dtype=float)
        velocity = np.asarray(state.velocity, dtype=float)
        pos3 = _floats3(position)
        vel3 = _floats3(velocity)
        vc = math.sqrt(vel3[0] * vel3[0] + vel3[1] * vel3[1] + vel3[2] * vel3[2])

        vf = filter_speed(self.speed, op.speed, sp.filter_alpha)  # eq. (2)
        s = direction(vf if abs(vf) > 1e-9 else op.speed, self.direction)
        index = self.index
        try:
            scan = self.scanner.scan(index, s, field, position)
        except Exception as exc:  # a broken map must not break the loop: treat as no map
            scan = _blind_scan(s, index, repr(exc))
        map_age = screened.map_age
        estimate_delay = float(now - state.time) if math.isfinite(state.time) else 0.0
        delay = min(max(map_age, 0.0) + max(estimate_delay, 0.0) + self.command_latency, av.max_map_age)
        # the reference sample at the index (eq. 4) as 9 plain floats, and the path's unit tangent
        # in direction s there (:func:`~mpc_teleop.progress.path_tangent`, zero at rest)
        ref_now = self.trajectory.sample_values(index)
        rx, ry, rz, tx, ty, tz = ref_now[:6]
        norm = max(math.sqrt(tx * tx + ty * ty + tz * tz), 1e-9)
        tx, ty, tz = s * (tx / norm), s * (ty / norm), s * (tz / norm)
        lag = tx * (rx - pos3[0]) + ty * (ry - pos3[1]) + tz * (rz - pos3[2])
        path_speed = tx * vel3[0] + ty * vel3[1] + tz * vel3[2]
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
            reaction_delay=delay,
        )
        law_error = ""
        try:
            decision = self.law.step(law_in)
            if not math.isfinite(decision.speed):
                raise FloatingPointError("law returned a non-finite speed")
        except Exception as exc:  # the step never raises: the supervisor stops as the analytic law would
            law_error = repr(exc)
            decision = _brake_to_rest(
                self.speed, av.braking_acceleration, ts, Status.LAW_FAILED_STOP, Reason.LAW_ERROR, law_error
            )

        # the supervisor's state machine: one status and one reason
        self.memory.observe(scan.collision_points, now)
        obstacle_age = self.memory.age(scan.obstacle, now) if scan.found else math.inf
        verdict = self.supervisor.step(
            Observation(
                time=now,
                law_status=decision.status if not law_error else Status.FREE,
                law_reason=decision.reason,
                law_detail=decision.detail,
                law_failed=bool(law_error),
                law_error=law_error,
                healthy=bool(state.healthy),
                estimate_fault=screened.state_fault or "",
                map_age=map_age,
                map_fault=screened.map_fault or "",
                map_readable=not scan.status_blind,
                map_error=scan.reason_blind,
                obstacle_ahead=scan.found,
                mav_distance=scan.mav_distance,
                obstacle_age=obstacle_age,
                path_speed=path_speed,
                mav_speed=vc,
            )
        )
        status = verdict.status
        # the decision flown: the law's, or the supervisor's stop on top of it
        law_speed, law_acceleration = decision.speed, decision.acceleration
        avoidance_active, stopping_distance = decision.avoidance_active, decision.stopping_distance
        if status in _BRAKE_TO_REST:
            stop = _brake_to_rest(
                self.speed, av.braking_acceleration, ts, status, verdict.reason, verdict.detail
            )
            law_speed, law_acceleration = stop.speed, stop.acceleration
            avoidance_active, stopping_distance = True, stop.stopping_distance
        elif status not in LAW_STATES:  # emergency, late-obstacle stop
            law_speed, law_acceleration, avoidance_active = 0.0, None, True

        # eqs. (3)-(6)
        speed = min(max(float(law_speed), -sp.max_speed), sp.max_speed)
        mu = time_multiplier(speed, sp.reference_speed)
        if law_acceleration is not None and status not in _BRAKE_TO_REST:
            dmu = law_acceleration / sp.reference_speed
        else:
            dmu = (mu - self._mu) / ts
        stabilizing = abs(speed) < sp.stabilize_below
        holding = status in (Status.EMERGENCY, Status.HOLD)
        if status is Status.LATE_OBSTACLE_STOP:
            # decelerate along the horizontal velocity at the hard-braking rate; the reference is
            # the point where the stop began (never moved towards the obstacle), height held
            if verdict.entered or self._hold_point is None:
                here = self._project(position, index)
                self._hold_index = here if s * (here - index) < 0 else index
                self._hold_point = position.copy()
            self.index = index = float(self._hold_index if self._hold_index is not None else index)
            ref = reference(self.trajectory, index, 0.0, 0.0, stabilizing=True)
            ref_pos = np.array([self._hold_point[0], self._hold_point[1], ref.position[2]])
            ref_vel = np.array([velocity[0], velocity[1], 0.0])
            ref_acc = -av.hard_braking_acceleration * ref_vel / max(float(np.linalg.norm(ref_vel)), 1e-9)
            ref3, vel_ref3, acc_ref3 = _floats3(ref_pos), _floats3(ref_vel), _floats3(ref_acc)
            ref_velocity = ref.velocity
            speed = mu = 0.0
        elif holding:
            # hold at a path point out of d_des, behind the obstacle: a MAV pushed in is brought
            # back out along the path; the hold point only ever moves away from the obstacle
            # "behind" is against the direction the hold began in: the law's speed dithering round
            # zero flips s, and behind would then lie past the obstacle
            if self._hold_direction is None:
                self._hold_direction = s
            hs = self._hold_direction
            start = index if self._hold_index is None or verdict.entered else self._hold_index
            back = self._retreat(start, hs, field, scan.obstacle)
            self._hold_index = back if hs * (back - start) <= 0 else start
            self._hold_point = None
            self.index = index = self._hold_index
            ref = reference(self.trajectory, index, 0.0, 0.0, stabilizing=True)
            ref3, vel_ref3, acc_ref3 = (
                _floats3(ref.position),
                _floats3(ref.velocity),
                _floats3(ref.acceleration),
            )
            ref_velocity = ref.velocity
            if status is Status.EMERGENCY:
                speed = mu = 0.0
            # in a hold the law's speed (under the stabilisation threshold) carries on: no jump in v_f
        else:
            self._hold_index = self._hold_point = None
            self._hold_direction = None
            # eqs. (4)-(6) as :func:`~mpc_teleop.progress.reference` computes them, on plain floats
            x, y, z, vx_i, vy_i, vz_i, ax_i, ay_i, az_i = ref_now
            ref3 = (x, y, z)
            if stabilizing:
                vel_ref3 = acc_ref3 = _ZERO3
            else:
                mu2 = mu * mu
                vel_ref3 = (mu * vx_i, mu * vy_i, mu * vz_i)
                acc_ref3 = (mu2 * ax_i + dmu * vx_i, mu2 * ay_i + dmu * vy_i, mu2 * az_i + dmu * vz_i)
            ref_velocity = np.array(vel_ref3)

        # a reference near or inside d_safe (a MAV that starts or was pushed in there, where the path
        # gives no way out behind it) is moved out along the field's gradient: the MAV is drawn away
        # from the obstacle, never held where gusts can push it closer. Far from every obstacle (the
        # MAV's clearance less its distance to the reference clears the target) no field query is made
        clearance = scan.clearance
        if math.isfinite(clearance):
            gap = math.sqrt((ref3[0] - pos3[0]) ** 2 + (ref3[1] - pos3[1]) ** 2 + (ref3[2] - pos3[2]) ** 2)
            if clearance - gap < self._retreat_clearance() + 1e-9:
                ref3 = _floats3(self._outside_safety(np.array(ref3), field))

        # eq. (9) with the external force fed forward, and the attitude it needs
        frozen = status not in _OBSERVER_RUNS or not state.healthy
        dist = self.disturbance.update3(vel3, frozen)
        u = pd_feedforward3(ref3, vel_ref3, acc_ref3, pos3, vel3, cfg.guidance, dist)
        self.disturbance.record(u, is_saturated(u, cfg.guidance))
        thrust, roll, pitch = acceleration_to_attitude(u, state.yaw, cfg.vehicle, cfg.guidance)

        # eqs. (10)-(13)
        yaw = self.yaw.step(self.trajectory, index, s, op.yaw_rate, op.yaw_mode, state.yaw, vc)

        # state for step k+1
        self.speed = speed
        self._mu = mu
        self.direction = s
        if not holding and status is not Status.LATE_OBSTACLE_STOP and not stabilizing:
            self.index = advance(index, mu, self.trajectory.n)
        command = AttitudeCommand(
            thrust=thrust, roll=roll, pitch=pitch, yaw_rate=yaw.rate, acceleration=np.array(u)
        )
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
            avoidance_active=avoidance_active,
            emergency=status in (Status.EMERGENCY, Status.LATE_OBSTACLE_STOP),
            status=status,
            reason=verdict.reason,
            detail=verdict.detail,
            law=decision.law,
            fallback=decision.fallback,
            fallback_kind=decision.fallback_kind,
            obstacle_ahead=scan.found,
            mav_distance=scan.mav_distance,
            clearance=scan.clearance,
            stopping_distance=stopping_distance,
            obstacle_index=scan.index,
            yaw_reference=yaw.reference,
            yaw_desired=yaw.desired,
            yaw_flipped=yaw.flipped,
            yaw_mode=op.yaw_mode.value,
            reference_position=np.array(ref3),
            reference_velocity=ref_velocity,
            input_clamped=clean.clamped,
            input_rejected=clean.rejected or screened.operator_rejected,
            map_age=map_age,
            reaction_delay=delay,
            obstacle_age=obstacle_age,
            disturbance=np.array(dist),
            solve_time=decision.solve_time,
            step_time=time.perf_counter() - t0,
        )
        return ControlOutput(command, diag)


_PUSH_OUT_STEPS = 3  # projections of a reference inside d_safe out of it (one suffices off corners)
_ZERO3 = (0.0, 0.0, 0.0)


def _same_key(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """Equal memo keys: the same field object (identity), then equal values."""
    return a[0] is b[0] and a[1:] == b[1:]


def _all_finite3(v: FloatArray) -> bool:
    """``np.all(np.isfinite(v))``, for a float64 3-vector on plain floats."""
    if type(v) is np.ndarray and v.shape == (3,) and v.dtype == np.float64:
        x, y, z = v.tolist()
        return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    return bool(np.all(np.isfinite(v)))


def _floats3(v: FloatArray) -> tuple[float, float, float]:
    x, y, z = v.tolist()
    return x, y, z


_BRAKE_TO_REST = frozenset(
    {Status.STALE_MAP_STOP, Status.ESTIMATE_LOST_STOP, Status.LAW_FAILED_STOP}
)  # the speed ramps down at a_stop; the reference acceleration is the ramp's own
_OBSERVER_RUNS = LAW_STATES | {Status.EMERGENCY}  # the disturbance observer integrates in these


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
    return PathScan.nothing_ahead(
        s, index, math.nan, status_blind=True, reason_blind=f"distance field failed: {why}"
    )
