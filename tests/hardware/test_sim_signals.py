"""``mpc-teleop sim`` ended by SIGTERM (a service manager, a CI timeout) leaves a readable MCAP log."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from hardware.logs import read_log


def test_sigterm_finishes_the_mcap_log(tmp_path: Path) -> None:
    log = tmp_path / "mission.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hardware", "sim", "wall", "--realtime", "--no-plots", "--quiet",
         "--out", str(tmp_path), "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 20000):
            time.sleep(0.2)  # flying in real time: the log grows
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    data = read_log(log)  # a cut file would raise LogError
    assert data.mission["name"] == "wall"
    assert len(data.telemetry) > 50
    assert data.telemetry[-1]["t"] > 0.5
