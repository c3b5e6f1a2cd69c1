"""A damaged tick log is never taken for a whole one (issue #13): ``wire.logcheck`` and
``shoal check`` name the first damage of a log that was truncated, extended, bit-flipped, or had
frames dropped or duplicated, and never print a traceback; a whole log passes."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coordinator.cli import main
from coordinator.runtime.run import run_scenario
from simworld.scenario import load_scenario
from wire.logcheck import scan_ticklog

EXAMPLES = int(os.environ.get("SHOAL_LOG_EXAMPLES", "150"))


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    """A short whole in-process run (paper-4.2 cut to 3 s): its directory."""
    import dataclasses

    scenario = dataclasses.replace(load_scenario("paper-4.2"), max_time_s=3.0)
    out = tmp_path_factory.mktemp("good") / "run"
    run_scenario(scenario, "inproc", out=out, quiet=True)
    return out


def frames_of(data: bytes) -> list[bytes]:
    out, pos = [], 0
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "little")
        out.append(data[pos:pos + 4 + n])
        pos += 4 + n
    return out


def check(run_dir: Path) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = main(["check", str(run_dir)])
    return code, o.getvalue(), e.getvalue()


def test_a_whole_log_is_whole(good_run):
    scan = scan_ticklog(good_run / "ticks.log")
    assert scan.damage is None and scan.integrity and scan.end["reason"] == "max_time"
    assert [r["t"] for r in scan.ticks] == list(range(31))
    assert check(good_run)[0] == 0


mutation = st.one_of(
    st.tuples(st.just("truncate"), st.integers(1, 10**9)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("flip"), st.lists(st.tuples(st.integers(0, 10**9), st.integers(1, 255)), min_size=1,
                                        max_size=3)),
    st.tuples(st.just("drop"), st.integers(0, 10**9)),
    st.tuples(st.just("duplicate"), st.integers(0, 10**9), st.integers(0, 10**9)),
)


def mutate(data: bytes, m) -> bytes:
    kind = m[0]
    if kind == "truncate":
        return data[: m[1] % len(data)]
    if kind == "append":
        return data + m[1]
    if kind == "flip":
        b = bytearray(data)
        for pos, mask in m[1]:
            b[pos % len(b)] ^= mask
        return bytes(b)
    frames = frames_of(data)
    if kind == "drop":
        del frames[m[1] % len(frames)]
    else:  # duplicate frame i, inserted at position j
        frames.insert(m[2] % (len(frames) + 1), frames[m[1] % len(frames)])
    return b"".join(frames)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(m=mutation)
def test_shoal_check_names_any_damage_and_never_prints_a_traceback(good_run, tmp_path_factory, m):
    data = (good_run / "ticks.log").read_bytes()
    bad = mutate(data, m)
    if bad == data:  # a flip that undid another
        return
    d = tmp_path_factory.mktemp("bad")
    (d / "ticks.log").write_bytes(bad)
    code, out, err = check(d)
    assert code == 1, (m, out, err)
    assert out.startswith("[log] damaged tick log: frame "), (m, out)
    assert "Traceback" not in out + err and "invariants checked only up to the damage" in out + err \
        or "invariants not checked" in out, (m, out, err)
    scan = scan_ticklog(d / "ticks.log")
    assert scan.damage is not None
    # the intact prefix is the good log's
    good = scan_ticklog(good_run / "ticks.log")
    assert scan.ticks == good.ticks[: len(scan.ticks)]
