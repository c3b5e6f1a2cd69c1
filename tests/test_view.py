"""Watching a run (coordinator/view/): the replay model, the server, the page in real headless
Chromium (replay at a tick, playing, a 100-robot replay, a live processes run), the animation and
the rosbag2 export."""

from __future__ import annotations

import contextlib
import http.client
import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coordinator.cli import main
from coordinator.view.export import TOPIC_GROUPS, TOPIC_OBSTACLES, TOPIC_PILOTS, TOPIC_ROBOTS, TOPIC_TARGETS
from coordinator.view.export import robot_topic, stamp_ns
from coordinator.view.headless import chromium_driver, missing_browser, state, wait_state
from coordinator.view.live import LiveFeed
from coordinator.view.replay import RunInfo, find_param, load_run
from coordinator.view.server import serve_replay, start_live_view
from coordinator.view.store import RunStore
from coordinator.view.synthetic import write_synthetic_run
from wire.ticklog import TickLogWriter, read_ticklog


def shoal(*argv: str) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = main(list(argv))
    return code, o.getvalue(), e.getvalue()


def logged_ticks(run_dir: Path) -> dict[int, dict]:
    return {r["t"]: r for r in read_ticklog(run_dir / "ticks.log") if r["k"] == "tick"}


def claims_at(run_dir: Path, tick: int) -> dict[int, tuple[int, bool]]:
    """robot -> (group, is_pilot) of its latest command at or before ``tick``."""
    out: dict[int, tuple[int, bool]] = {}
    for t, rec in sorted(logged_ticks(run_dir).items()):
        if t > tick:
            break
        for c in rec["cmds"]:
            out[c[0]] = (c[4], bool(c[5]))
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """paper-4.2 and paper-4.2 with kill:pilot@4, in-process."""
    base = tmp_path_factory.mktemp("view")
    out = {"split": base / "paper-4.2", "fault": base / "kill-pilot"}
    assert shoal("run", "paper-4.2", "--runtime", "inproc", "--out", str(out["split"]), "--quiet")[0] == 0
    assert shoal("run", "paper-4.2", "--runtime", "inproc", "--out", str(out["fault"]), "--quiet",
                 "--fault", "kill:pilot@4")[0] == 0
    return out


@pytest.fixture(scope="module")
def browser():
    why = missing_browser()
    if why:
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    driver = chromium_driver()
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def split_server(runs):
    server = serve_replay(runs["split"])
    yield server
    server.stop()


def open_page(driver, url: str):
    driver.get(url)
    return wait_state(driver, lambda s: s["frames"] > 0 and s["tick"] is not None)


# -- the replay model ----------------------------------------------------------------------


def test_replay_frames_hold_the_logged_poses_groups_and_pilots(runs):
    run = runs["split"]
    replay = load_run(run)
    ticks = logged_ticks(run)
    assert replay.info.comm_radius_m > 0 and replay.info.sensing_radius_m > 0 and replay.info.capture_radius_m > 0
    assert [f.t for f in replay.frames] == sorted(ticks)
    assert replay.end["reason"] == "foraged"
    for f in replay.frames[::25] + replay.frames[-1:]:
        assert f.poses == ticks[f.t]["poses"]
        claims = claims_at(run, f.t)
        assert f.groups == [claims.get(p[0], (-1, False))[0] for p in f.poses]
        assert f.pilots == [p[0] for p in f.poses if claims.get(p[0], (-1, False))[1]]
    last = replay.frames[-1]
    assert {g for g in last.groups} == {0, 1} and len(last.pilots) == 2  # the split: two groups, two pilots
    assert [tg[1] for tg in last.targets] == [2, 2]  # both captured
    captures = [e for f in replay.frames for e in f.events if e["kind"] == "capture"]
    assert {(e["target"], e["robot"]) for e in captures} == {(tg[0], tg[2]) for tg in last.targets}
    assert any(e["kind"] == "epoch" for f in replay.frames for e in f.events)


def test_fault_run_marks_the_dead_pilot(runs):
    replay = load_run(runs["fault"])
    death = next(e for f in replay.frames for e in f.events if e["kind"] == "death")
    after = next(f for f in replay.frames if f.t > death["t"])
    assert death["robot"] not in [p[0] for p in after.poses]
    assert [g[0] for g in after.ghosts] == [death["robot"]]
    assert any(e["kind"] == "fault" for f in replay.frames for e in f.events)


def test_radii_are_read_whatever_the_params_layout():
    assert find_param({"sensing": {"comm_radius_m": 25.0}}, "comm_radius_m") == 25.0
    assert find_param({"physics": {"comm_radius_m": 30}}, "comm_radius_m", ("sensing", "physics")) == 30.0
    assert find_param({"brain": {"x": {"comm_radius_m": 12.5}}}, "comm_radius_m") == 12.5
    assert find_param({"sensing": {"comm_radius_m": "far"}}, "comm_radius_m") is None
    assert find_param(None, "comm_radius_m") is None
    base = {"k": "header", "world": [10, 10], "robots": [0], "targets": [], "obstacles": [[0, "disc", 5.0, 5.0, 4.0]]}
    old = RunInfo.from_header({**base, "params": {"sensing": {"comm_radius_m": 100.0, "sensing_radius_m": 8.0}}})
    new = RunInfo.from_header({**base, "physics": {"comm_radius_m": 25.0, "sensing_radius_m": 6.0},
                               "brain": {"gossip": {"range_margin_m": 1.0}}})
    assert (old.comm_radius_m, old.sensing_radius_m, new.comm_radius_m, new.sensing_radius_m) == (100, 8, 25, 6)
    info = RunInfo.from_header(base)
    assert info.comm_radius_m is None and info.sensing_radius_m is None
    cells = sum(int(r[3] - r[1]) for r in info.obstacles[0].rects)  # 1 m columns
    assert cells == sum(1 for x in range(10) for y in range(10) if ((x - 5) ** 2 + (y - 5) ** 2) / 4 <= 1)


def test_store_drops_duplicates_waits_for_the_header_and_fills_gaps(runs):
    records = list(read_ticklog(runs["split"] / "ticks.log"))
    header, ticks = records[0], [r for r in records if r["k"] == "tick"]
    store = RunStore(live=True)
    filled = []
    store.add(ticks[1])  # before the header: waits
    assert store.count == 0
    store.add(header)
    store.add(ticks[0])  # older than what the header released: dropped
    assert store.ticks == [ticks[1]["t"]]
    store.gap_filler = lambda: filled.append(True) or [store.add(r) for r in ticks[2:5]]
    store.add(ticks[6])  # a gap: the filler is asked once, then the record is stored
    assert filled == [True] and store.ticks == [t["t"] for t in ticks[1:5]] + [ticks[6]["t"]]
    store.add(ticks[6])
    store.add("garbage")
    assert store.count == 5
    snap = json.loads(store.snapshot(3))
    assert snap["start"] == 3 and [f["t"] for f in snap["frames"]] == store.ticks[3:] and snap["info"]["world"] == [70, 70]


def test_live_feed_takes_only_its_run_and_counts_garbage():
    import asyncio
    import msgpack

    store = RunStore(live=True)
    feed = LiveFeed(store, asyncio.new_event_loop(), "tcp/127.0.0.1:1", "*")
    header = {"k": "header", "world": [10, 10], "robots": [0], "targets": [], "obstacles": []}
    feed._take("shoal/v1/runA/log", msgpack.packb(header))
    feed._take("shoal/v1/runB/log", msgpack.packb({"k": "tick", "t": 0, "s": 0.0, "poses": [[0, 1.0, 1.0, 0.0]]}))
    feed._take("shoal/v1/runA/log", b"\xc1 not msgpack")
    feed._take("shoal/v1/runA/tick", msgpack.packb({"k": "end"}))
    assert store.run_id == "runA" and store.count == 0 and store.rejected == 2
    feed._take("shoal/v1/runA/log", msgpack.packb({"k": "tick", "t": 0, "s": 0.0, "poses": [[0, 1.0, 1.0, 0.0]]}))
    assert store.ticks == [0]
    feed.loop.close()


# -- errors and the server -----------------------------------------------------------------


def test_a_bad_run_dir_is_a_clear_error(tmp_path):
    code, _out, err = shoal("view", str(tmp_path / "nonexistent"))
    assert code == 2 and err.startswith("shoal: error: no run directory") and "Traceback" not in err
    assert shoal("view", str(tmp_path))[2].startswith("shoal: error:")  # no ticks.log
    (tmp_path / "ticks.log").write_bytes(b"")
    assert "empty" in shoal("view", str(tmp_path))[2]
    (tmp_path / "ticks.log").write_bytes(b"\x05\x00\x00\x00\xc1\xc1\xc1\xc1\xc1")
    assert shoal("view", str(tmp_path))[2].startswith("shoal: error:")
    with TickLogWriter(tmp_path / "t2.log") as w:
        w.write({"k": "tick", "t": 0})
    (tmp_path / "t2.log").rename(tmp_path / "ticks.log")
    assert "header" in shoal("view", str(tmp_path))[2]
    assert shoal("export", str(tmp_path / "nope"), "--format", "rosbag2")[0] == 2
    assert shoal("plot", "anim", str(tmp_path / "nope"))[0] == 2
    code, _out, err = shoal("view", "--live")
    assert code == 2 and "live" in err


def get(url: str, path: str, host: str | None = None) -> tuple[int, bytes, dict]:
    hostport = url.split("/")[2]
    conn = http.client.HTTPConnection(hostport, timeout=10)
    conn.request("GET", path, headers={"Host": host or hostport})
    resp = conn.getresponse()
    body = resp.read()
    conn.close()
    return resp.status, body, dict(resp.getheaders())


def test_server_serves_only_the_page_and_the_runs_data_on_loopback(split_server, runs):
    url = split_server.url
    assert url.startswith("http://127.0.0.1:")
    for path in ("/", "/view.js", "/view.css", "/run.json"):
        assert get(url, path)[0] == 200, path
    status, body, headers = get(url, "/run.json")
    data = json.loads(body)
    assert headers["Content-Type"].startswith("application/json") and "default-src 'self'" in get(url, "/")[2][
        "Content-Security-Policy"]
    assert data["live"] is False and data["end"]["reason"] == "foraged"
    assert len(data["frames"]) == len(logged_ticks(runs["split"]))
    for path in ("/ticks.log", "/metrics.json", "/../ticks.log", "/static/view.js", "/etc/passwd", "/%2e%2e/ticks.log"):
        assert get(url, path)[0] == 404, path
    assert get(url, "/", host="evil.example:80")[0] == 403
    assert b"<canvas" in get(url, "/")[1] and b"http" not in get(url, "/")[1].replace(b"http-equiv", b"")


def test_shoal_view_prints_its_url_serves_and_stops_on_ctrl_c(runs):
    import signal

    proc = subprocess.Popen([sys.executable, "-m", "coordinator", "view", str(runs["split"])],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("shoal view: http://127.0.0.1:"), line
        url = line.split()[2]
        status, body, _ = get(url, "/run.json")
        assert status == 200 and json.loads(body)["info"]["scenario"] == "paper-4.2"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
        assert "Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# -- the page in headless Chromium ---------------------------------------------------------


def test_page_paused_at_a_tick_reports_exactly_the_logged_poses(browser, split_server, runs):
    ticks = logged_ticks(runs["split"])
    last = max(ticks)
    for t in (0, 1, 57, 150, last):
        s = open_page(browser, f"{split_server.url}?tick={t}&paused=1")
        assert s["tick"] == t and s["playing"] is False
        assert s["poses"] == ticks[t]["poses"]
        assert s["time_s"] == ticks[t]["s"]
        claims = claims_at(runs["split"], t)
        assert s["groups"] == [[p[0], claims.get(p[0], (-1, False))[0]] for p in ticks[t]["poses"]]
        assert s["pilots"] == [p[0] for p in ticks[t]["poses"] if claims.get(p[0], (-1, False))[1]]
        assert s["ended"] is True and s["live"] is False and s["last_tick"] == last
    assert [tg[1] for tg in s["targets"]] == ["captured", "captured"]


def test_playing_advances_and_the_controls_step_pause_and_seek(browser, split_server):
    s = open_page(browser, f"{split_server.url}?tick=20&speed=2")
    assert s["playing"] is True
    s = wait_state(browser, lambda s: s["tick"] > 25)
    assert s["playing"] is True
    browser.find_element("id", "play").click()
    s = wait_state(browser, lambda s: not s["playing"])
    paused_at = s["tick"]
    time.sleep(0.3)
    assert state(browser)["tick"] == paused_at
    browser.find_element("id", "step-fwd").click()
    assert wait_state(browser, lambda s: s["tick"] == paused_at + 1)["playing"] is False
    browser.find_element("id", "step-back").click()
    browser.find_element("id", "step-back").click()
    wait_state(browser, lambda s: s["tick"] == paused_at - 1)
    browser.find_element("id", "to-start").click()
    wait_state(browser, lambda s: s["tick"] == 0)
    tl = browser.find_element("id", "timeline")
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(browser).move_to_element(tl).click().perform()  # the middle of the timeline
    s = wait_state(browser, lambda s: s["tick"] > 50)
    assert s["playing"] is False and s["tick"] < s["last_tick"] - 50
    browser.find_element("id", "to-end").click()
    assert wait_state(browser, lambda s: s["tick"] == s["last_tick"])["playing"] is False
    speed = browser.find_element("id", "speed")
    from selenium.webdriver.support.ui import Select

    Select(speed).select_by_value("8")
    browser.find_element("id", "play").click()  # at the end: plays from the start
    s = wait_state(browser, lambda s: s["playing"] and s["speed"] == 8 and 0 < s["tick"] < s["last_tick"])


def test_fault_run_page_shows_the_death_and_the_events(browser, runs):
    replay = load_run(runs["fault"])
    death = next(e for f in replay.frames for e in f.events if e["kind"] == "death")
    server = serve_replay(runs["fault"])
    try:
        s = open_page(browser, f"{server.url}?tick={death['t'] + 30}&paused=1")
        assert [g[0] for g in s["ghosts"]] == [death["robot"]]
        assert death["robot"] not in [p[0] for p in s["poses"]]
        assert s["events"] >= 4  # epochs, the fault, the death, captures
        text = browser.find_element("id", "events").text
        assert f"r{death['robot']} dies" in text and "fault kill:pilot@4" in text
    finally:
        server.stop()


def test_a_100_robot_replay_plays(browser, tmp_path):
    run = write_synthetic_run(tmp_path / "syn", robots=100, ticks=400, kill_at=100)
    server = serve_replay(run)
    try:
        s = open_page(browser, f"{server.url}?speed=8&links=1&sensing=1")
        assert s["robots"] == 100 and s["frames"] == 400
        s = wait_state(browser, lambda s: s["tick"] > 120)
        assert len(s["poses"]) == 99 and len(s["ghosts"]) == 1
        assert s["fps"] > 0 and s["draws"] > 10  # the number itself is measured by `headless fps`
    finally:
        server.stop()


@pytest.mark.slow
def test_live_view_of_a_processes_run_follows_it_then_becomes_its_replay(browser, tmp_path):
    run = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.2", "--runtime", "processes",
                             "--out", str(run), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    stop = None
    try:
        deadline = time.monotonic() + 60
        while not (run / "live.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the run never wrote live.json"
            time.sleep(0.02)
        url, stop = start_live_view(None, None, run)
        browser.get(url)
        seen = []  # (tick, last_tick) sampled while the run runs
        while True:
            s = state(browser)
            if s is not None and s["ended"]:
                break
            if s is not None and s["tick"] is not None:
                assert s["live"] is True and s["following"] is True
                seen.append(s["tick"])
            assert time.monotonic() < deadline + 60, f"the live view never saw the end: {s}"
            time.sleep(0.03)
        assert proc.wait(60) == 0
        ticks = logged_ticks(run)
        assert len(set(seen)) >= 3 and seen == sorted(seen), seen  # it advanced while the run ran
        assert s["followed_ticks"] >= 3 and s["live_frames"] > 0
        end = next(r for r in read_ticklog(run / "ticks.log") if r["k"] == "end")
        assert s["last_tick"] == end["t"] and s["playing"] is False
        # the same page is now the run's replay
        s = wait_state(browser, lambda s: s["tick"] == end["t"])
        assert s["poses"] == ticks[end["t"]]["poses"] and s["frames"] == len(ticks)
        browser.find_element("id", "to-start").click()
        s = wait_state(browser, lambda s: s["tick"] == min(ticks))
        assert s["poses"] == ticks[min(ticks)]["poses"]
        browser.find_element("id", "play").click()
        wait_state(browser, lambda s: s["playing"] and s["tick"] > min(ticks))
    finally:
        if stop is not None:
            stop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# -- animation and export ------------------------------------------------------------------


def test_plot_anim_writes_a_playable_gif(tmp_path):
    from PIL import Image

    from coordinator.view.anim import frame_indices

    run = tmp_path / "paper-4.3"
    assert shoal("run", "paper-4.3", "--runtime", "inproc", "--out", str(run), "--quiet")[0] == 0
    out = tmp_path / "anim.gif"
    code, printed, _err = shoal("plot", "anim", str(run), "-o", str(out), "--every", "40", "--dpi", "30")
    assert code == 0 and printed.strip() == str(out)
    n = len(logged_ticks(run))
    with Image.open(out) as im:
        assert im.format == "GIF" and im.is_animated
        assert im.n_frames == len(frame_indices(n, 40))
        assert im.size == (180, 192)  # figsize 6.0 x 6.4 in at 30 dpi
    code, _o, err = shoal("plot", "anim", str(run), "-o", str(tmp_path / "a.avi"))
    assert code == 2 and ".gif or an .mp4" in err


def test_export_rosbag2_reads_back_one_pose_per_robot_and_tick_and_the_markers(runs, tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    run = runs["fault"]
    out = tmp_path / "bag"
    code, printed, _ = shoal("export", str(run), "--format", "rosbag2", "-o", str(out))
    assert code == 0 and printed.strip() == str(out)
    assert any(p.suffix == ".mcap" for p in out.iterdir())
    ticks = logged_ticks(run)
    ts = get_typestore(Stores.ROS2_JAZZY)
    got: dict[str, list] = {}
    with Reader(out) as bag:
        assert {c.topic: c.msgtype for c in bag.connections}[TOPIC_ROBOTS] == "geometry_msgs/msg/PoseArray"
        for conn, stamp, raw in bag.messages():
            got.setdefault(conn.topic, []).append((stamp, ts.deserialize_cdr(raw, conn.msgtype)))
    stamps = [stamp_ns(ticks[t]["s"]) for t in sorted(ticks)]
    assert [s for s, _ in got[TOPIC_ROBOTS]] == stamps
    for (stamp, msg), t in zip(got[TOPIC_ROBOTS], sorted(ticks)):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        assert [(p.position.x, p.position.y) for p in msg.poses] == [(x, y) for _r, x, y, _h in ticks[t]["poses"]]
    for rid in load_run(run).info.robots:
        alive = [t for t in sorted(ticks) if rid in [p[0] for p in ticks[t]["poses"]]]
        msgs = got[robot_topic(rid)]
        assert [s for s, _ in msgs] == [stamp_ns(ticks[t]["s"]) for t in alive]  # one per tick alive
        for (_s, m), t in zip(msgs, alive):
            x, y, h = next(p[1:] for p in ticks[t]["poses"] if p[0] == rid)
            assert (m.pose.position.x, m.pose.position.y) == (x, y)
            assert math.isclose(2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w) % (2 * math.pi),
                                h % (2 * math.pi), abs_tol=1e-9)
    assert len(got[robot_topic(3)]) < len(ticks)  # the killed pilot
    (s0, obstacles), = got[TOPIC_OBSTACLES]
    assert s0 == stamps[0] and obstacles.markers[1].ns == "obstacles"
    assert len(obstacles.markers[1].points) == 31 * 2  # rect 20..50 x 30..31
    for topic in (TOPIC_TARGETS, TOPIC_GROUPS, TOPIC_PILOTS):
        assert [s for s, _ in got[topic]] == stamps
    _s, last_targets = got[TOPIC_TARGETS][-1]
    assert [m.ns for m in last_targets.markers if m.ns == "targets"] == ["targets", "targets"]
    _s, groups = got[TOPIC_GROUPS][-1]
    assert sorted(m.id for m in groups.markers if m.ns == "robots") == sorted(p[0] for p in ticks[max(ticks)]["poses"])
    _s, pilots = got[TOPIC_PILOTS][-1]
    assert len([m for m in pilots.markers if m.ns == "pilots"]) == len(load_run(run).frames[-1].pilots) > 0
    assert shoal("export", str(run), "--format", "rosbag2", "-o", str(out))[0] == 2  # exists: refused
