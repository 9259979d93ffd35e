"""The operator's page in a real browser (Debian chromium through Playwright), during a mission.

Screenshots (phone portrait and landscape, laptop) go to $MPC_TELEOP_SCREENSHOTS if set, else to
the test's temporary directory.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hardware.gui import GroundStation, GroundStationConfig, LiveOperator, RealtimePacer
from hardware.sim import scenarios
from hardware.sim.runner import Simulation, TruthField
from hardware.sim.scenarios import field_region
from mpc_teleop.field import DistanceField
from mpc_teleop.params import ControllerConfig

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORTS = {"phone-portrait": (390, 844), "phone-landscape": (844, 390), "laptop": (1366, 768)}

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="Debian chromium is not installed (apt-get install -y chromium)"
)


@functools.cache
def _wall():
    """The wall mission and a coarse ground-truth map of it (built once: the EDT is the slow part)."""
    sc = scenarios.get("wall")
    return sc, TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.2)


class Mission:
    """A wall mission paced at ``speedup`` times real time in a thread, with a ground station."""

    def __init__(
        self, duration: float, speedup: float, interactive: bool = False, field_provider: Any = None
    ) -> None:
        self.scenario = dataclasses.replace(_wall()[0], duration=duration)
        self.config = ControllerConfig()
        self.operator = LiveOperator() if interactive else None
        self.station = GroundStation(
            GroundStationConfig(ws_port=0, http_port=0, telemetry_rate_hz=15.0),
            self.scenario.trajectory,
            self.config,
            name="wall",
            world=self.scenario.world,
            operator=self.operator,
        ).start()
        self.sent: dict[float, dict] = {}
        last = [None]

        def record(t, state, d, cmd) -> None:
            m = self.station.last_message
            if m is not None and m is not last[0]:
                last[0] = m
                self.sent[round(m["t"], 6)] = m

        pacer = RealtimePacer(self.config.timestep, speedup)
        self.station.late_steps = lambda: pacer.late_steps  # the page's late-step readout
        self.sim = Simulation(
            self.scenario,
            self.config,
            field_provider=field_provider or _wall()[1],
            sinks=[self.station.sink, record, pacer],
            operator=self.operator,
        )
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            self.result = self.sim.run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def __enter__(self) -> Mission:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.thread.join(120)
        self.station.stop()

    @property
    def page_url(self) -> str:
        return f"http://127.0.0.1:{self.station.http_port}/"


def two_decimals(v: float) -> str:
    """What the page writes for a value: two decimals, and a value that rounds to zero as "0.00"
    (never "-0.00")."""
    t = f"{v:.2f}"
    return t[1:] if t == "-0.00" else t


def _values(page) -> tuple[dict[str, str], dict[str, str]]:
    """The data-value and the text of every element that shows a value, read at one instant."""
    both = page.evaluate(
        """() => Object.fromEntries([...document.querySelectorAll('[data-value]')].map(
            e => [e.id, [e.dataset.value, e.textContent]]))"""
    )
    return {k: v[0] for k, v in both.items()}, {k: v[1] for k, v in both.items()}


def _shots_dir(tmp_path: Path) -> Path:
    d = Path(os.environ.get("MPC_TELEOP_SCREENSHOTS", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


def test_four_areas_show_the_telemetry_and_screenshots(browser, tmp_path: Path) -> None:
    shots = _shots_dir(tmp_path)
    with Mission(duration=16.0, speedup=3.0) as mission:
        pages = {}
        for name, (w, h) in VIEWPORTS.items():
            page = browser.new_page(viewport={"width": w, "height": h}, device_scale_factor=1)
            page.goto(mission.page_url)
            pages[name] = page
        page = pages["laptop"]
        page.wait_for_function("document.getElementById('v-real').dataset.value !== ''", timeout=20000)
        # wait for the braking in front of the crates (the interesting screen), then compare
        page.wait_for_function("document.getElementById('status').dataset.value === 'braking'", timeout=30000)
        checked = 0
        for _ in range(5):
            shown, text = _values(page)
            msg = mission.sent.get(round(float(shown["mission-time"]), 6))
            assert msg is not None, f"the page shows t={shown['mission-time']}, never sent"
            assert float(shown["v-real"]) == pytest.approx(msg["speed_real"], abs=1e-9)
            assert float(shown["v-operator"]) == pytest.approx(msg["speed_operator"], abs=1e-9)
            assert float(shown["v-filtered"]) == pytest.approx(msg["speed_filtered"], abs=1e-9)
            assert float(shown["progress"]) == pytest.approx(100 * msg["progress"], abs=1e-9)
            assert float(shown["arc"]) == pytest.approx(msg["arc_length"], abs=1e-9)
            real = math.degrees(msg["yaw"])
            assert (float(shown["yaw"]) - real + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-6)
            ref = math.degrees(msg["yaw_reference"])
            assert (float(shown["yaw-ref"]) - ref + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-6)
            assert float(shown["clearance"]) == pytest.approx(msg["clearance"], abs=1e-9)
            assert shown["status"] == msg["status"]
            assert shown["law"] == msg["law"] in ("analytic", "mpc")  # the law that decided the step
            assert shown["link"] == "ok"
            assert shown["late-steps"] == str(msg["late_steps"])  # the paced loop's late periods
            assert not page.locator("#chip-late").is_hidden()
            # the text a person reads agrees with the value (2 decimals)
            assert text["v-filtered"] == two_decimals(msg["speed_filtered"])
            assert text["clearance"] == f"{two_decimals(msg['clearance'])} m"
            checked += 1
            page.wait_for_timeout(150)
        assert checked == 5
        for name, p in pages.items():
            p.wait_for_timeout(100)
            p.screenshot(path=str(shots / f"gui-{name}.png"), full_page=True)
            # nothing overflows sideways on any screen
            assert p.evaluate("document.documentElement.scrollWidth <= window.innerWidth + 1"), name
            p.close()
    assert mission.error is None
    assert all((shots / f"gui-{n}.png").stat().st_size > 10000 for n in VIEWPORTS)


def test_page_reconnects_after_the_server_restarts(browser) -> None:
    with Mission(duration=4.0, speedup=1.0) as mission:
        page = browser.new_page(viewport={"width": 844, "height": 390})
        page.goto(mission.page_url)
        page.wait_for_function("document.getElementById('link').dataset.value === 'ok'", timeout=15000)
        port = mission.station.ws_port
        mission.station.server.stop()
        page.wait_for_function("document.getElementById('link').dataset.value !== 'ok'", timeout=15000)
        from hardware.gui.rosbridge import RosbridgeServer

        # a new server on the same port, the way a restarted ground station comes back
        server = RosbridgeServer(dataclasses.replace(mission.station.config, ws_port=port))
        server.advertise("/mpc_teleop/telemetry", "mpc_teleop/Telemetry")
        server.page_port = mission.station.http_port  # the page's origin, which the server checks
        mission.station.server = server
        server.start()
        page.wait_for_function("document.getElementById('link').dataset.value === 'ok'", timeout=20000)
        page.close()


def test_on_screen_controls_fly_only_with_the_token(browser) -> None:
    with Mission(duration=6.0, speedup=1.0, interactive=True) as mission:
        op = mission.operator
        locked = browser.new_page(viewport={"width": 390, "height": 844})
        locked.goto(mission.page_url)
        locked.wait_for_selector("#area-controls:not([hidden])", timeout=15000)
        assert locked.is_hidden("#controls")
        locked.fill("#token", "not-the-token")
        locked.click("#unlock button")
        locked.wait_for_timeout(600)
        assert locked.is_hidden("#controls")
        assert op.received == 0

        page = browser.new_page(viewport={"width": 390, "height": 844})
        page.goto(mission.page_url + "#token=" + mission.station.config.token)
        page.wait_for_selector("#controls:not([hidden])", timeout=15000)
        assert "token" not in page.url  # taken off the address bar
        page.click("#btn-fwd")
        page.click("#btn-fwd")
        page.wait_for_function(
            "Number(document.getElementById('v-operator').dataset.value) > 0.4", timeout=10000
        )
        assert op(0.0).speed == pytest.approx(0.5)
        page.click("#btn-stop")
        page.wait_for_timeout(400)
        assert op(0.0).speed == 0.0
        page.click("#btn-fwd")
        page.wait_for_timeout(300)
        assert op(0.0).speed == pytest.approx(0.25)
        page.close()
        locked.close()
        # the page is gone: after the dead-man timeout the operator input is a stop
        import time

        time.sleep(mission.station.config.deadman_timeout + 0.3)
        assert op(0.0).speed == 0.0
    assert mission.error is None


class _SeenUpTo(DistanceField):
    """The wall's true field, observed only where x < ``x_max`` (a camera that never saw further)."""

    def __init__(self, inner: DistanceField, x_max: float) -> None:
        self.inner, self.x_max = inner, x_max

    @property
    def stamp(self) -> float:
        return float(self.inner.stamp)

    def query(self, points):
        return self.inner.query(points)

    def observed(self, points):
        return np.atleast_2d(np.asarray(points, dtype=float))[:, 0] < self.x_max


class _SeenUpToProvider:
    def __init__(self, x_max: float) -> None:
        self.truth, self.x_max = _wall()[1], x_max

    def update(self, t: float, plant: Any = None) -> DistanceField:
        return _SeenUpTo(self.truth.update(t, plant), self.x_max)


def test_the_page_says_the_path_ahead_is_not_seen(browser) -> None:
    # the wall mission starts at x = 5 m; its map has observed nothing beyond x = 9 m, and unknown
    # space fails closed: the speed is limited, and the page says why in the words of the step
    with Mission(duration=20.0, speedup=2.0, field_provider=_SeenUpToProvider(9.0)) as mission:
        page = browser.new_page(viewport={"width": 390, "height": 844})
        page.goto(mission.page_url)
        page.wait_for_function(
            "document.getElementById('reason').textContent.includes('path ahead not seen')", timeout=30000
        )
        shown, text = _values(page)
        msg = mission.sent.get(round(float(shown["mission-time"]), 6))
        assert msg is not None and "path ahead not seen" in msg["reason"]
        assert text["reason"] == shown["reason"] == msg["reason"]
        page.close()
    assert mission.error is None
    s = mission.result.summary
    assert s["speed_limits_s"].get("path_not_seen", 0.0) > 1.0
    assert max(mission.result.series["x"]) < 9.0 - ControllerConfig().avoidance.desired_distance + 0.1
