"""The vehicle link: what the on-board runtime (:mod:`hardware.runtime`) talks to, one interface.

A link gives the runtime its clock and what the vehicle reported since the last control period
(:class:`VehicleStatus`: arming, control mode, landed state, and the sensor messages of
:mod:`perception.messages` that came over it), and takes one attitude command per period. Two
implementations:

- :class:`PlantLink` here: the simulator's plant in the same process, stepped once per control
  period (optionally behind a command latency), with a rigid floor under it so a mission starts
  and ends on the ground;
- the MAVLink link to an autopilot (real or simulated) in :mod:`hardware.mavlink`.

The runtime never asks which one it has.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from mpc_teleop.state import AttitudeCommand
from perception.messages import AttitudeSample, PoseSample

from .sim.plant import QuadrotorPlant


@dataclass(frozen=True)
class VehicleStatus:
    """What the vehicle reported for one control period.

    Attributes:
        time: the control clock at this period, s (the runtime's ``now``).
        messages: everything received since the last period, in arrival order: sensor messages
            (:data:`perception.messages.SensorMessage`) and operator messages (MANUAL_CONTROL,
            RC_CHANNELS), for the runtime to hand to its sources.
        armed: the motors are armed.
        in_control_mode: the autopilot takes our setpoints (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS).
        mode: the autopilot's mode, for messages.
        connected: False once the autopilot's heartbeat is lost (the runtime stops streaming).
        on_ground: the autopilot's landed state (None: it does not say).
    """

    time: float
    messages: tuple[Any, ...] = ()
    armed: bool = True
    in_control_mode: bool = True
    mode: str = ""
    connected: bool = True
    on_ground: bool | None = None


class VehicleLink(Protocol):
    """One vehicle behind one interface (see the module docstring)."""

    def start(self) -> VehicleStatus:
        """Connect and wait until the vehicle is ready to be flown (armed in its control mode).
        Raises (the link's own error) when it is not; the runtime then aborts before take-off."""
        ...

    def next(self) -> VehicleStatus | None:
        """Wait for the next control period; None when none came (a lockstep autopilot that went
        quiet): the runtime then only checks ``connected`` again."""
        ...

    def send(self, command: AttitudeCommand, yaw: float) -> None:
        """Fly ``command`` until the next period; ``yaw`` is the vehicle's current yaw estimate
        (rad), for links that send an attitude rather than a yaw rate."""
        ...

    def land(self) -> None:
        """Hand the landing to the autopilot (the failsafe when no position is left)."""
        ...

    def disarm(self) -> None:
        """Stop the motors (after touch-down)."""
        ...


@dataclass(frozen=True)
class Floor:
    """The rigid ground under the simulated vehicle.

    Attributes:
        height: z of the floor surface, m (world ENU).
        gear: height of the body origin above the floor when standing on it (the landing gear), m.
    """

    height: float = 0.0
    gear: float = 0.1


@dataclass
class PlantLink:
    """The simulator's plant as a vehicle link, one control period per :meth:`next`.

    Each period it reports the autopilot's view of the plant, as a real autopilot streams it: its
    position estimate (:class:`~perception.messages.PoseSample`, the plant's state plus its
    configured white noise) and attitude (:class:`~perception.messages.AttitudeSample`). The
    other sensors (IMU, telemeter, cameras) are :mod:`hardware.sim.sensors`.

    Commands reach the plant ``latency_steps`` periods after they were sent (hover before the
    first). With a ``floor``, the plant stands on it: the plant itself has no contact model, so
    after each step the link puts a vehicle that sank under ``floor.height + floor.gear`` back on
    it at rest (a rigid floor and landing gear), as a real vehicle sits on its legs before take-off.

    Attributes:
        plant: the simulated vehicle.
        timestep: the control period, s.
        latency_steps: command latency, periods.
        hover: the command held before the first sent one reaches the plant.
        floor: the ground, or None (a vehicle that starts and stays in the air).
        attitude: send the plant's attitude with the pose (False when the simulated IMU stream of
            :mod:`hardware.sim.sensors` carries the autopilot's attitude estimate, with its errors).
    """

    plant: QuadrotorPlant
    timestep: float
    hover: AttitudeCommand
    latency_steps: int = 0
    floor: Floor | None = None
    attitude: bool = True
    armed: bool = True
    steps: int = 0
    contacts: int = 0  # periods the floor held the vehicle up
    _pending: deque[AttitudeCommand] = field(default_factory=deque)

    def __post_init__(self) -> None:
        if self.latency_steps < 0:
            raise ValueError(f"PlantLink.latency_steps = {self.latency_steps}: must not be negative")
        self._pending = deque([self.hover] * self.latency_steps)
        self._ground_contact()

    def _status(self) -> VehicleStatus:
        s = self.plant.measured_state()
        t = self.steps * self.timestep
        messages: list[Any] = [PoseSample(t, s.position, s.velocity)]
        if self.attitude:
            messages.append(AttitudeSample(t, s.roll, s.pitch, s.yaw))
        return VehicleStatus(t, tuple(messages), armed=self.armed, on_ground=self.on_ground)

    @property
    def on_ground(self) -> bool:
        """Standing on the floor (always False without one)."""
        if self.floor is None:
            return False
        return bool(self.plant.position[2] <= self.floor.height + self.floor.gear + 1e-6)

    def start(self) -> VehicleStatus:
        return self._status()

    def next(self) -> VehicleStatus:
        return self._status()

    def send(self, command: AttitudeCommand, yaw: float) -> None:
        self._pending.append(command if self.armed else AttitudeCommand(0.0, 0.0, 0.0, 0.0))
        self.plant.step(self._pending.popleft(), self.timestep)
        self.steps += 1
        self._ground_contact()

    def land(self) -> None:
        """The simulated autopilot has no landing of its own: the runtime's landing is the only one."""

    def disarm(self) -> None:
        self.armed = False
        self._pending = deque([AttitudeCommand(0.0, 0.0, 0.0, 0.0)] * len(self._pending))

    def _ground_contact(self) -> None:
        if self.floor is None:
            return
        rest = self.floor.height + self.floor.gear
        p = self.plant
        if p.position[2] < rest:
            p.position[2] = rest
            if p.velocity[2] < 0:
                p.velocity = np.zeros(3)
                p.acceleration = np.zeros(3)
            self.contacts += 1
