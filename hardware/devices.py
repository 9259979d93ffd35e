"""Operator devices on the ground station: a gamepad or a USB radio through SDL (pygame), and a
keyboard fallback in the terminal.

A device gives normalised sticks and switches (:class:`Sticks`); ``mpc-teleop joystick`` turns them
into MANUAL_CONTROL (:func:`hardware.operator_input.to_manual_control`). A USB radio (a transmitter in
joystick mode) shows up in SDL as a joystick whose axes are its channels.
"""

from __future__ import annotations

import os
import select
import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Sticks:
    speed: float  # -1..1, forward positive
    yaw: float  # -1..1, right positive
    relative: bool  # yaw-mode switch
    gui: bool  # GUI switch


class Gamepad:
    """An SDL joystick: ``speed_axis`` and ``yaw_axis`` are axis indices, switches are buttons.

    Runs headless (SDL's dummy video driver); raises RuntimeError if no joystick is attached.
    """

    def __init__(
        self,
        index: int = 0,
        speed_axis: int = 1,
        yaw_axis: int = 3,
        invert_speed: bool = True,
        mode_button: int = 0,
        gui_button: int = 1,
    ) -> None:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        from hardware.extras import require

        pygame = require("pygame", "hardware", "a gamepad or USB radio")

        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() <= index:
            raise RuntimeError(f"no joystick {index} (found {pygame.joystick.get_count()}); try --keyboard")
        self.pg = pygame
        self.js = pygame.joystick.Joystick(index)
        self.name = self.js.get_name()
        self.speed_axis, self.yaw_axis, self.invert = speed_axis, yaw_axis, invert_speed
        self.mode_button, self.gui_button = mode_button, gui_button
        self._relative = False
        self._last_mode = False

    def read(self) -> Sticks:
        self.pg.event.pump()
        js = self.js
        speed = js.get_axis(self.speed_axis) * (-1.0 if self.invert else 1.0)  # SDL: stick up is negative
        yaw = js.get_axis(self.yaw_axis) if js.get_numaxes() > self.yaw_axis else 0.0
        pressed = bool(js.get_button(self.mode_button)) if js.get_numbuttons() > self.mode_button else False
        if pressed and not self._last_mode:  # a button toggles the yaw mode
            self._relative = not self._relative
        self._last_mode = pressed
        gui = bool(js.get_button(self.gui_button)) if js.get_numbuttons() > self.gui_button else False
        return Sticks(float(speed), float(yaw), self._relative, gui)

    def close(self) -> None:
        self.pg.quit()


class Keyboard:
    """Terminal keys: w/s speed up/down by steps, a/d yaw left/right (held for one period), space stops,
    m toggles the yaw mode, g the GUI switch."""

    def __init__(self, step: float = 0.25) -> None:
        import termios
        import tty

        if not sys.stdin.isatty():
            raise RuntimeError("--keyboard needs a terminal on standard input (it is redirected)")
        self.fd = sys.stdin.fileno()
        try:
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        except termios.error as exc:
            raise RuntimeError(f"--keyboard cannot use this terminal: {exc}") from None
        self.step = step
        self.speed = 0.0
        self.relative = False
        self.gui = False
        self.name = "keyboard"

    def read(self) -> Sticks:
        yaw = 0.0
        while select.select([self.fd], [], [], 0)[0]:
            key = os.read(self.fd, 1).decode(errors="ignore").lower()
            if key == "w":
                self.speed = min(self.speed + self.step, 1.0)
            elif key == "s":
                self.speed = max(self.speed - self.step, -1.0)
            elif key == " ":
                self.speed = 0.0
            elif key == "a":
                yaw = -1.0
            elif key == "d":
                yaw = 1.0
            elif key == "m":
                self.relative = not self.relative
            elif key == "g":
                self.gui = not self.gui
        return Sticks(self.speed, yaw, self.relative, self.gui)

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
