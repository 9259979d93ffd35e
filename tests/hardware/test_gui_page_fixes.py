"""The operator's page's fixes, each in a real browser (Debian chromium through Playwright) on a phone
and a laptop viewport, fed by the real ground station with telemetry of a real mission (edited
where a case needs it): STOP above the fold, dimmed areas on link loss, no "-0.00", progress
readouts that fit, the last-feasible dot over the obstacle mark, a visible wrong-token message,
the banner's number labelled, and who has control on every page. The page's rosbridge client is
roslibjs (the official build of the npm package ``roslib``), so these are also roslibjs tests; a
bare roslibjs client is tested at the end."""

from __future__ import annotations

import dataclasses
import functools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from hardware.gui import GroundStation, GroundStationConfig, LiveOperator
from hardware.gui.station import CONTROL_TOPIC
from hardware.gui.webpage import _load_static
from hardware.sim.runner import Simulation
from hardware.telemetry import TELEMETRY_TOPIC
from mpc_teleop.params import ControllerConfig
from tests.hardware.test_gui_page import CHROMIUM, _wall

VIEWPORTS = {"phone": (390, 844), "laptop": (1366, 768)}
pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="Debian chromium is not installed (apt-get install -y chromium)"
)


@functools.cache
def _flown() -> list[dict[str, Any]]:
    """Telemetry of the wall mission's first 12 s (the approach and the braking), as sent."""
    sc = dataclasses.replace(_wall()[0], duration=12.0)
    station = GroundStation(
        GroundStationConfig(ws_port=0, http_port=0), sc.trajectory, ControllerConfig(), world=sc.world
    )
    out: list[dict[str, Any]] = []

    def keep(*_: Any) -> None:
        m = station.last_message
        if m is not None and (not out or out[-1] is not m):
            out.append(m)

    Simulation(sc, ControllerConfig(), field_provider=_wall()[1], sinks=[station.sink, keep]).run()
    return out


@contextmanager
def ground_station(
    interactive: bool = False, switch: dict | None = None
) -> Iterator[tuple[GroundStation, threading.Event, dict]]:
    """A ground station publishing one telemetry message (``current["msg"]``) at 20 Hz, and the
    remote's GUI switch (``switch["on"]``) when given."""
    sc = _wall()[0]
    op = LiveOperator() if interactive else None
    st = GroundStation(GroundStationConfig(ws_port=0, http_port=0), sc.trajectory, ControllerConfig(), name="wall",
                       world=sc.world, operator=op,
                       gui_switch=(lambda: switch["on"]) if switch is not None else None).start()  # fmt: skip
    current = {"msg": _flown()[-1]}
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            st.server.publish(TELEMETRY_TOPIC, current["msg"])
            st.publish_gui_switch()
            time.sleep(0.05)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield st, stop, current
    finally:
        stop.set()
        th.join(2)
        st.stop()


def _open(browser, st: GroundStation, view: str, token: bool = False):
    w, h = VIEWPORTS[view]
    page = browser.new_page(viewport={"width": w, "height": h}, device_scale_factor=1)
    page.goto(f"http://127.0.0.1:{st.http_port}/" + (f"#token={st.config.token}" if token else ""))
    page.wait_for_function("document.getElementById('v-real').dataset.value !== ''", timeout=15000)
    return page


@pytest.mark.parametrize("view", VIEWPORTS)
def test_stop_is_above_the_fold(browser, view: str) -> None:
    with ground_station(interactive=True) as (st, _, _):
        page = _open(browser, st, view, token=True)
        page.wait_for_selector("#controls:not([hidden])", timeout=10000)
        box = page.locator("#btn-stop").bounding_box()
        assert box is not None
        assert box["y"] >= 0 and box["y"] + box["height"] <= VIEWPORTS[view][1], box  # no scrolling needed
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_link_loss_dims_every_area(browser, view: str) -> None:
    with ground_station() as (st, stop, _):
        page = _open(browser, st, view)
        live = page.evaluate("getComputedStyle(document.getElementById('area-velocity')).opacity")
        assert float(live) == 1.0
        stop.set()
        st.server.stop()
        page.wait_for_function("document.getElementById('link').dataset.value !== 'ok'", timeout=10000)
        for area in ("area-velocity", "area-progress", "area-compass", "area-distance", "area-topview"):
            opacity = page.evaluate(f"getComputedStyle(document.getElementById('{area}')).opacity")
            assert float(opacity) < 0.5, area
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_no_negative_zero_and_progress_readouts_fit(browser, view: str) -> None:
    with ground_station() as (st, _, current):
        msg = dict(_flown()[-1])
        msg.update(speed_real=-0.001, speed_operator=-0.0, speed_filtered=-0.004, yaw=-0.001,
                   arc_length=1234.56, length=2345.67, progress=0.5263)  # fmt: skip
        current["msg"] = msg
        page = _open(browser, st, view)
        page.wait_for_function("document.getElementById('arc').dataset.value === '1234.56'", timeout=10000)
        text = page.inner_text("body")
        assert "-0.00" not in text and "-0.0 " not in text and "-0°" not in text
        assert page.inner_text("#v-real") == "0.00" and page.inner_text("#v-filtered") == "0.00"
        # every readout of the progress area fits in its box
        overflow = page.evaluate(
            """() => [...document.querySelectorAll('#area-progress dd, #area-progress dt')]
                 .filter(e => e.scrollWidth > e.clientWidth + 1
                   || e.getBoundingClientRect().right > e.closest('.area').getBoundingClientRect().right + 1)
                 .map(e => e.id || e.textContent)"""
        )
        assert overflow == []
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_last_feasible_dot_is_visible_over_the_obstacle_mark(browser, view: str) -> None:
    with ground_station() as (st, _, current):
        msg = dict(_flown()[-1])
        point = [float(v) for v in _wall()[0].trajectory.position[-1]]  # away from the MAV's arrow
        msg.update(
            obstacle_point=point, last_feasible=point, obstacle_ahead=True
        )  # the worst case: one place
        current["msg"] = msg
        page = _open(browser, st, view)
        page.wait_for_function(
            "(x) => { const s = window.mpcTeleopState; return s.view !== null && s.last && s.last.last_feasible"
            " && s.last.last_feasible[0] === x; }",
            arg=point[0],
            timeout=10000,
        )
        page.wait_for_timeout(300)  # a frame drawn with it
        rgb = page.evaluate(
            """(p) => { const s = window.mpcTeleopState, cv = document.getElementById('topview');
                 const x = s.view.X(p[0]), y = s.view.Y(p[1]);
                 return [...cv.getContext('2d').getImageData(Math.round(x), Math.round(y), 1, 1).data].slice(0, 3); }""",
            point,
        )
        assert rgb[1] > 120 and rgb[0] < 80, rgb  # the dot's green, not the mark's red
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_a_wrong_token_is_said_so(browser, view: str) -> None:
    with ground_station(interactive=True) as (st, _, _):
        page = _open(browser, st, view)
        page.wait_for_selector("#area-controls:not([hidden])", timeout=10000)
        assert page.is_hidden("#token-error")
        page.fill("#token", "not-the-token")
        page.click("#unlock button")
        page.wait_for_selector("#token-error:not([hidden])", timeout=5000)
        assert "wrong access token" in page.inner_text("#token-error")
        assert page.get_attribute("#token", "aria-invalid") == "true"
        assert page.is_hidden("#controls")
        page.fill("#token", st.config.token)
        page.click("#unlock button")
        page.wait_for_selector("#controls:not([hidden])", timeout=5000)
        assert page.is_hidden("#token-error")
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_banner_number_says_what_it_is(browser, view: str) -> None:
    braking = [m for m in _flown() if m["status"] == "braking"]
    assert braking, "the wall mission brakes in its first 12 s"
    with ground_station() as (st, _, current):
        current["msg"] = braking[-1]
        page = _open(browser, st, view)
        page.wait_for_function("document.getElementById('status').dataset.value === 'braking'", timeout=10000)
        reason = page.inner_text("#reason")
        # the number in the banner is named: the obstacle's distance ("m ahead") or the path left
        assert "path left to the stop point" in reason or "m ahead" in reason, reason
        assert "ahead along the path" not in reason
        page.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_who_has_control_is_on_every_page_and_handed_over_explicitly(browser, view: str) -> None:
    with ground_station(interactive=True) as (st, _, _):
        a = _open(browser, st, view, token=True)
        # nobody had control: the first page that flies (its 10 Hz dead-man stream) takes it
        a.wait_for_function("document.getElementById('control-holder').textContent === 'you'", timeout=5000)
        holder = a.evaluate("window.mpcTeleopState.me")
        b = _open(browser, st, view, token=True)
        viewer = _open(browser, st, view)
        for p in (b, viewer):  # every page shows who has control
            p.wait_for_function(
                f"document.getElementById('control-holder').textContent === 'page {holder}'", timeout=5000
            )
        b.wait_for_timeout(500)
        assert st.control.holder == holder  # b's controls did not take it
        assert b.inner_text("#btn-take") == "take over"
        b.click("#btn-take")
        b.wait_for_function("document.getElementById('control-holder').textContent === 'you'", timeout=5000)
        a.wait_for_function(
            "document.getElementById('control-holder').textContent.startsWith('page ')", timeout=5000
        )
        assert st.control.handovers == 1
        for p in (a, b, viewer):
            p.close()


@pytest.mark.parametrize("view", VIEWPORTS)
def test_the_remotes_gui_switch_changes_the_view(browser, view: str) -> None:
    switch = {"on": False}
    with ground_station(switch=switch) as (st, _, _):
        page = _open(browser, st, view)
        page.wait_for_function("document.getElementById('view-mode').dataset.value === 'areas'", timeout=5000)

        def top(element: str) -> float:
            box = page.locator(element).bounding_box()
            assert box is not None
            return float(box["y"])

        assert top("#area-topview") > top("#area-velocity")  # Fig. 5's four areas first
        switch["on"] = True
        page.wait_for_function("document.getElementById('view-mode').dataset.value === 'map'", timeout=5000)
        assert top("#area-topview") < top("#area-velocity")  # the map view: the top view first
        assert page.evaluate("document.body.classList.contains('map-view')")
        switch["on"] = False
        page.wait_for_function("document.getElementById('view-mode').dataset.value === 'areas'", timeout=5000)
        page.close()


def test_a_bare_roslibjs_client_reads_telemetry_and_calls_services(browser) -> None:
    """roslibjs on its own (no page code): subscribe, call_service, authenticate, publish."""
    roslib = _load_static()["/vendor/roslib.min.js"][0].decode()
    with ground_station(interactive=True) as (st, _, _):
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{st.http_port}/config.json")  # the page's own origin
        page.add_script_tag(content=roslib)
        got = page.evaluate(
            """([port, token, control]) => new Promise((resolve, reject) => {
                 const ros = new ROSLIB.Ros({ url: `ws://127.0.0.1:${port}/` });
                 const out = {};
                 ros.on('error', (e) => reject(String(e)));
                 ros.on('connection', () => {
                   new ROSLIB.Topic({ ros, name: '/mpc_teleop/telemetry' }).subscribe((m) => { out.t = m.t; });
                   new ROSLIB.Topic({ ros, name: control }).subscribe((m) => { out.holder = m.holder; });
                   ros.getTopics((r) => { out.topics = r.topics; });
                   ros.authenticate(token);
                   new ROSLIB.Topic({ ros, name: '/mpc_teleop/operator_input', messageType: 'mpc_teleop/OperatorInput' })
                     .publish(new ROSLIB.Message({ speed: 0.3, yaw_rate: 0.0 }));
                   setTimeout(() => resolve(out), 1500);
                 });
               })""",
            [st.ws_port, st.config.token, CONTROL_TOPIC],
        )
        assert got["t"] == pytest.approx(_flown()[-1]["t"])
        assert "/mpc_teleop/telemetry" in got["topics"]
        assert got["holder"] is not None  # its input took control
        assert st.operator is not None and st.operator.received >= 1 and st.operator.rejected == 0
        page.close()
