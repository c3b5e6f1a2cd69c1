"""Driving the page in headless Chromium (Selenium with the system browser and driver).

- ``chromium_driver()``: a Selenium WebDriver on Debian's ``/usr/bin/chromium`` and
  ``/usr/bin/chromedriver`` (paths given explicitly: selenium-manager never downloads anything),
  headless, with the flags a closed network needs (no sync, no component updates, no QUIC...) and
  a fresh profile directory removed on ``quit()``.
- ``wait_state(driver, predicate)``: polls ``window.shoal`` until ``predicate(state)`` holds.
- ``python -m coordinator.view.headless fps``: serves a synthetic N-robot replay, plays it and
  prints the page's own ``window.shoal.fps`` and ``draw_ms``.
- ``python -m coordinator.view.headless lag``: runs a scenario with robot processes, follows it
  with a live view and prints how many ticks the page is behind the tick log on disk (sampled:
  page first, then the file, so a sample includes one browser round trip).
- ``python -m coordinator.view.headless shot RUN_DIR --tick T -o FILE.png``: a screenshot.

Selenium is a test dependency (``pip install -e '.[test]'``); ``make test`` installs Chromium.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--disable-extensions", "--disable-dev-shm-usage",
         "--no-default-browser-check", "--hide-scrollbars", "--mute-audio")


def missing_browser() -> Optional[str]:
    """Why headless Chromium cannot run here (None when it can)."""
    for p in (CHROMIUM, CHROMEDRIVER):
        if not p.exists():
            return f"{p} not found (apt-get install chromium chromium-driver; `make test` does it)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    return None


def chromium_driver(width: int = 1400, height: int = 900):
    """A headless Chromium WebDriver; call ``quit()`` on it (that also removes its profile)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    why = missing_browser()
    if why:
        raise RuntimeError(why)
    profile = tempfile.mkdtemp(prefix="shoal-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for f in FLAGS:
        opts.add_argument(f)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.add_argument(f"--window-size={width},{height}")
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    quit_ = driver.quit

    def quit_and_clean() -> None:
        try:
            quit_()
        finally:
            shutil.rmtree(profile, ignore_errors=True)

    driver.quit = quit_and_clean  # type: ignore[method-assign]
    return driver


def state(driver) -> Optional[dict]:
    """``window.shoal`` (None before the page's first frame)."""
    return driver.execute_script("return window.shoal === undefined ? null : window.shoal;")


def wait_state(driver, predicate: Callable[[dict], Any], timeout_s: float = 20.0, poll_s: float = 0.05) -> dict:
    """The first ``window.shoal`` for which ``predicate`` is true; ``TimeoutError`` with the last
    state seen otherwise."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = state(driver)
        if last is not None and predicate(last):
            return last
        time.sleep(poll_s)
    summary = {k: last.get(k) for k in ("tick", "frames", "playing", "ended", "status", "live")} if last else None
    raise TimeoutError(f"window.shoal never satisfied the condition; last state: {summary}")


def measure_fps(url: str, seconds: float = 6.0, speed: float = 4.0, query: str = "") -> dict:
    """Play ``url`` at ``speed`` (page options ``query``, e.g. ``links=1``) and sample the page's
    own fps and draw time once a second."""
    driver = chromium_driver()
    try:
        driver.get(f"{url}?speed={speed}" + (f"&{query}" if query else ""))
        wait_state(driver, lambda s: s["frames"] > 0 and s["playing"])
        time.sleep(1.5)  # let the page's 1 s fps window fill
        fps, draw_ms, ticks = [], [], []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            s = state(driver)
            if not s["playing"]:  # reached the end: start over
                driver.execute_script("document.getElementById('to-start').click();"
                                      "document.getElementById('play').click();")
                time.sleep(1.5)
                continue
            fps.append(s["fps"])
            draw_ms.append(s["draw_ms"])
            ticks.append(s["tick"])
            time.sleep(1.0)
        return {"fps_median": statistics.median(fps), "fps_min": min(fps), "draw_ms_median": statistics.median(draw_ms),
                "samples": len(fps), "robots": s["robots"], "frames": s["frames"]}
    finally:
        driver.quit()


def screenshot(url: str, out: Path, tick: int, query: str = "", width: int = 1400, height: int = 900) -> Path:
    """A PNG of the page paused at ``tick``."""
    driver = chromium_driver(width, height)
    try:
        driver.get(f"{url}?tick={tick}&paused=1{'&' + query if query else ''}")
        wait_state(driver, lambda s: s["tick"] is not None and s["frames"] > 0)
        time.sleep(0.3)
        driver.save_screenshot(str(out))
    finally:
        driver.quit()
    return out


def last_logged_tick(path: Path) -> Optional[int]:
    from wire.ticklog import read_ticklog

    last = None
    if not path.is_file():
        return None
    for rec in read_ticklog(path):
        if rec.get("k") == "tick":
            last = rec["t"]
    return last


def measure_lag(scenario: str, clock: str, out: Path) -> dict:
    """Run ``scenario`` (processes runtime) into ``out``, follow it live, sample the lag."""
    import subprocess

    from coordinator.view.server import start_live_view

    proc = subprocess.Popen([sys.executable, "-m", "coordinator", "run", scenario, "--runtime", "processes",
                             "--clock", clock, "--out", str(out), "--quiet"], stdout=subprocess.DEVNULL)
    driver = chromium_driver()
    stop = None
    lags: list[int] = []
    try:
        while not (out / "live.json").exists():
            if proc.poll() is not None:
                raise RuntimeError("the run ended before writing live.json")
            time.sleep(0.02)
        url, stop = start_live_view(None, None, out)
        driver.get(url)
        while True:
            s = state(driver)
            if s is not None and s["ended"]:
                break
            on_disk = last_logged_tick(out / "ticks.log")
            if s is not None and s["last_tick"] is not None and on_disk is not None and s["following"]:
                lags.append(on_disk - s["last_tick"])
            time.sleep(0.05)
        proc.wait(60)
    finally:
        driver.quit()
        if stop is not None:
            stop()
        if proc.poll() is None:
            proc.kill()
    lags.sort()
    return {"samples": len(lags), "median": statistics.median(lags) if lags else None,
            "p90": lags[int(0.9 * (len(lags) - 1))] if lags else None, "max": max(lags) if lags else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.view.headless", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    f = sub.add_parser("fps", help="the page's fps on a synthetic replay of N robots")
    f.add_argument("--robots", type=int, default=100)
    f.add_argument("--ticks", type=int, default=1200)
    f.add_argument("--seconds", type=float, default=8.0)
    f.add_argument("--speed", type=float, default=4.0)
    f.add_argument("--query", default="", help="extra page options, e.g. 'links=1&sensing=1&trails=-1'")
    lg = sub.add_parser("lag", help="ticks a live view is behind a processes run")
    lg.add_argument("--scenario", default="paper-4.2")
    lg.add_argument("--clock", choices=["lockstep", "realtime"], default="realtime")
    s = sub.add_parser("shot", help="a screenshot of a run's page paused at a tick")
    s.add_argument("run_dir")
    s.add_argument("--tick", type=int, required=True)
    s.add_argument("-o", "--out", type=Path, required=True)
    s.add_argument("--query", default="")
    args = p.parse_args(argv)
    from coordinator.view.server import serve_replay

    if args.what == "fps":
        from coordinator.view.synthetic import write_synthetic_run

        with tempfile.TemporaryDirectory(prefix="shoal-fps-") as tmp:
            run_dir = write_synthetic_run(Path(tmp) / "run", robots=args.robots, ticks=args.ticks)
            server = serve_replay(run_dir)
            try:
                res = measure_fps(server.url, args.seconds, args.speed, args.query)
            finally:
                server.stop()
        print(f"{res['robots']} robots, {res['frames']} ticks, speed {args.speed}x"
              f"{' (' + args.query + ')' if args.query else ''}: page fps median {res['fps_median']:.1f} "
              f"(min {res['fps_min']:.1f}, {res['samples']} samples), draw {res['draw_ms_median']:.2f} ms/frame")
        return 0
    if args.what == "lag":
        with tempfile.TemporaryDirectory(prefix="shoal-lag-") as tmp:
            res = measure_lag(args.scenario, args.clock, Path(tmp) / "run")
        print(f"{args.scenario} ({args.clock}, processes): live view behind the tick log by median {res['median']} "
              f"p90 {res['p90']} max {res['max']} ticks ({res['samples']} samples)")
        return 0
    server = serve_replay(args.run_dir)
    try:
        print(screenshot(server.url, args.out, args.tick, args.query))
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
