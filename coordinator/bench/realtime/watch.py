"""Beside a real-time run: every robot's latest ``Report`` heard from the side, and a CPU hog."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Optional


class ReportWatch:
    """Every robot's latest ``Report`` of one processes run: waits for the run's ``live.json``
    (written once its router is up) and subscribes to the reports as the read-only observer."""

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)
        self.reports: dict[int, dict] = {}
        self.error: Optional[str] = None
        self._stop = threading.Event()
        self._bus = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from wire import codec
        from wire.keys import Keys
        from wire.messages import Report
        from wire.zenoh_bus import ZenohBus

        live = self.run_dir / "live.json"
        while not live.exists():
            if self._stop.wait(0.2):
                return
        try:
            info = json.loads(live.read_text())
            guard = codec.RejectCounter("bench-realtime")

            def on_report(key: str, payload: bytes) -> None:
                msg = guard.decode(payload, key, expect=Report)
                if msg is not None:
                    with self._lock:
                        self.reports[msg.sender] = dict(msg.counts)

            config = info.get("zenoh_config")
            self._bus = ZenohBus(info["endpoint"], name="bench-realtime",
                                 config_path=config if config and Path(config).exists() else None)
            self._sub = self._bus.subscribe(Keys(info["run_id"]).report_all(), on_report)
        except Exception as exc:  # the bench goes on without the robots' counters
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> dict[int, dict]:
        self._stop.set()
        self._thread.join(timeout=5)
        if self._bus is not None:
            try:
                self._bus.close()
            except Exception:
                pass
        with self._lock:
            return dict(self.reports)


class Hog:
    """A busy loop in its own process (one core), killed on ``stop``."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)
