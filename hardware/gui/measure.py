"""What the ground station costs the control loop, and its telemetry latency.

``python -m hardware.gui.measure [--seconds S] [--clients N]`` flies the wall mission (unpaced,
coarse ground-truth map) with the ground station and the MCAP log as sinks, N WebSocket clients
subscribed to the telemetry, and prints a Markdown table: time spent in each sink per control
step (median, p99, max) and the delay from the sink's hand-off to a client's reception.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from websockets.sync.client import connect

    from hardware.gui import GroundStation, GroundStationConfig
    from hardware.logs import MissionLog
    from hardware.sim import scenarios
    from hardware.sim.runner import Simulation, TruthField
    from hardware.sim.scenarios import field_region
    from hardware.telemetry import TELEMETRY_TOPIC
    from mpc_teleop.params import ControllerConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="mission time flown (default 20 s)")
    ap.add_argument("--clients", type=int, default=4, help="subscribed WebSocket clients (default 4)")
    args = ap.parse_args(argv)

    sc = dataclasses.replace(scenarios.get("wall"), duration=args.seconds)
    cfg = ControllerConfig()
    fld = TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.25)
    station = GroundStation(GroundStationConfig(ws_port=0, http_port=0), sc.trajectory, cfg).start()
    tmp = Path(tempfile.mkdtemp())
    log = MissionLog(tmp / "m.mcap", mission={"name": "measure"}, trajectory=sc.trajectory, world=sc.world)
    handed: dict[int, float] = {}
    costs: dict[str, list[float]] = {"ground station sink": [], "MCAP log sink": []}

    def timed(name: str, sink):
        def run(t, s, d, c) -> None:
            t0 = time.perf_counter()
            before = station.last_message
            sink(t, s, d, c)
            costs[name].append(time.perf_counter() - t0)
            m = station.last_message
            if m is not None and m is not before:
                handed[m["seq"]] = t0

        return run

    received: list[list[tuple[int, float]]] = [[] for _ in range(args.clients)]
    stop = threading.Event()

    def listen(k: int) -> None:
        with connect(f"ws://127.0.0.1:{station.ws_port}/", max_size=None) as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": TELEMETRY_TOPIC}))
            while not stop.is_set():
                try:
                    m = json.loads(ws.recv(timeout=0.5))
                except TimeoutError:
                    continue
                received[k].append((m["msg"]["seq"], time.perf_counter()))

    threads = [threading.Thread(target=listen, args=(k,), daemon=True) for k in range(args.clients)]
    for th in threads:
        th.start()
    time.sleep(0.5)
    sim = Simulation(
        sc,
        cfg,
        field_provider=fld,
        sinks=[timed("ground station sink", station.sink), timed("MCAP log sink", log.sink)],
    )
    result = sim.run()
    bare = Simulation(sc, cfg, field_provider=fld).run()
    time.sleep(0.5)
    stop.set()
    for th in threads:
        th.join(2)
    log.close(result.summary, t=args.seconds)
    station.stop()

    rows = []
    for name, v in costs.items():
        a = np.asarray(v) * 1e6
        rows.append((name, np.median(a), np.percentile(a, 99), a.max(), "µs per control step"))
    for label, res in (("controller step, with these sinks", result), ("controller step, no sinks", bare)):
        step = res.series["step_time"] * 1e6
        rows.append((label, np.median(step), np.percentile(step, 99), step.max(), "µs"))
    lat = np.array([(t - handed[s]) * 1e3 for r in received for s, t in r if s in handed])
    if len(lat):
        rows.append(("telemetry hand-off to client", np.median(lat), np.percentile(lat, 99), lat.max(), "ms"))
    sent = len(handed)
    got = [len(r) for r in received]
    print(f"wall mission, {args.seconds:g} s, {args.clients} clients, {sent} telemetry messages sent\n")
    print("| | median | p99 | max | unit |\n|---|---|---|---|---|")
    for name, med, p99, mx, unit in rows:
        print(f"| {name} | {med:.1f} | {p99:.1f} | {mx:.1f} | {unit} |")
    print(f"\nreceived per client: {got}; MCAP records dropped: {log.dropped}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
