"""Scripted operators: timelines of speed, yaw rate and yaw mode."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from mpc_teleop.operator import OperatorInput, YawMode


@dataclass(frozen=True)
class Segment:
    """From ``start`` (s) on, until the next segment: hold these inputs."""

    start: float
    speed: float  # v_des, m/s
    yaw_rate: float = 0.0  # omega_des, rad/s
    mode: YawMode = YawMode.ABSOLUTE


class ScriptedOperator:
    """Piecewise-constant operator inputs; before the first segment, everything is zero."""

    def __init__(self, segments: Sequence[Segment]) -> None:
        if not segments:
            raise ValueError("a scripted operator needs at least one segment")
        starts = [s.start for s in segments]
        if starts != sorted(starts):
            raise ValueError("segments must be in time order")
        self.segments = tuple(segments)

    def at(self, t: float) -> OperatorInput:
        current = None
        for seg in self.segments:
            if seg.start <= t:
                current = seg
            else:
                break
        if current is None:
            return OperatorInput(0.0, 0.0, self.segments[0].mode)
        return OperatorInput(current.speed, current.yaw_rate, current.mode)

    @property
    def end(self) -> float:
        return self.segments[-1].start
