"""wire.keys (key builders, parsers, spatial cells) and wire.bus key-expression semantics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wire import keys
from wire.bus import BadKeyExpr, check_key, check_key_expr, key_matches
from wire.keys import CellGrid, Keys, MalformedKey

K = Keys("run_1-A")

# ------------------------------------------------------------------ key expression semantics

# docs/zenoh.md section 2, verified there by delivery through a router
ZENOH_MD_TABLE = [
    ("swarm/pose/3/4/*", "swarm/pose/3/4/r1", True),
    ("swarm/pose/3/4/*", "swarm/pose/3/5/r2", False),
    ("swarm/pose/3/4/*", "swarm/pose/3/4/r1/extra", False),
    ("swarm/pose/3/4/*", "swarm/pose/3/4", False),
    ("swarm/pose/3/4/**", "swarm/pose/3/4", True),
    ("swarm/pose/3/4/**", "swarm/pose/3/4/r1/x", True),
    ("swarm/pose/3$*/4/*", "swarm/pose/3/4/r1", True),
    ("swarm/pose/3$*/4/*", "swarm/pose/35/4/r1", True),
    ("swarm/pose/3$*/4/*", "swarm/pose/13/4/r1", False),
]

MORE = [
    ("a/**/b", "a/b", True),
    ("a/**/b", "a/x/y/b", True),
    ("**/b", "b", True),
    ("**", "a/b/c", True),
    ("a/$*b$*c", "a/bc", True),
    ("a/$*b$*c", "a/xbyc", True),
    ("a/$*b$*c", "a/xcyb", False),
    ("x/$*b", "x/b", True),
    ("a/*", "a/@x", False),  # verbatim chunks are never matched by wildcards
    ("a/**", "a/b/@c", False),
    ("a/**/@c", "a/b/@c", True),
    ("a/@x", "a/@x", True),
    ("a/b", "a/b", True),
    ("a/b", "a/bb", False),
]


@pytest.mark.parametrize("expr,key,expected", ZENOH_MD_TABLE + MORE)
def test_key_matches_table(expr, key, expected):
    assert key_matches(expr, key) is expected


@pytest.mark.parametrize("bad", ["**/*", "a/**/**", "a//b", "/a", "a/", "po*se", "a/$*", "a?", "a#", "a/b$", "a/$*$*", "", "a/*b"])
def test_invalid_key_exprs_rejected(bad):
    with pytest.raises(BadKeyExpr):
        check_key_expr(bad)


@pytest.mark.parametrize("good", ["-1", "3.5", "r_1-a", "a b/ä", "*/**", "a/b$*c", "@a/b"])
def test_valid_key_exprs_accepted(good):
    assert check_key_expr(good) == good


def test_concrete_key_refuses_wildcards():
    with pytest.raises(BadKeyExpr):
        check_key("a/*")
    assert check_key("a/b") == "a/b"


_chunks = st.sampled_from(["a", "b", "ab", "ba", "@a", "1", "-1"])
_pat_chunks = st.sampled_from(["a", "b", "ab", "*", "**", "a$*", "$*b", "a$*b", "@a", "$*a$*"])


@settings(max_examples=400, deadline=None)
@given(st.lists(_pat_chunks, min_size=1, max_size=5), st.lists(_chunks, min_size=1, max_size=5))
def test_key_matches_agrees_with_zenoh(pat, key):
    """Our validity and matching agree with zenoh's own KeyExpr (no network involved)."""
    zenoh = pytest.importorskip("zenoh")
    expr, k = "/".join(pat), "/".join(key)
    try:
        zexpr = zenoh.KeyExpr(expr)
        z_ok = True
    except zenoh.ZError:
        z_ok = False
    try:
        check_key_expr(expr)
        ok = True
    except BadKeyExpr:
        ok = False
    assert ok == z_ok, expr
    if ok:
        assert key_matches(expr, k) == zexpr.intersects(zenoh.KeyExpr(k)), (expr, k)


# ------------------------------------------------------------------------- builders/parsers


def test_key_layout():
    assert K.root == "shoal/v1/run_1-A"
    assert K.pose(-3, 4, 17) == "shoal/v1/run_1-A/pose/-3/4/17"
    assert K.sense(2) == "shoal/v1/run_1-A/sense/2"
    assert K.cmd(2) == "shoal/v1/run_1-A/cmd/2"
    assert K.alive(2) == "shoal/v1/run_1-A/alive/2"
    assert K.alive_simworld() == "shoal/v1/run_1-A/alive/simworld"
    assert K.ctl() == "shoal/v1/run_1-A/ctl"
    assert K.report(9) == "shoal/v1/run_1-A/report/9"
    assert K.tick() == "shoal/v1/run_1-A/tick"
    assert K.pose_all() == "shoal/v1/run_1-A/pose/**"
    assert K.cell_subscription(1, -2) == "shoal/v1/run_1-A/pose/1/-2/*"
    for e in (K.pose_all(), K.cell_subscription(1, -2), K.alive_all(), K.cmd_all(), K.run_all()):
        check_key_expr(e)


def test_every_built_key_is_matched_by_its_wildcards():
    assert key_matches(K.cell_subscription(1, -2), K.pose(1, -2, 5))
    assert not key_matches(K.cell_subscription(1, -2), K.pose(1, -3, 5))
    assert key_matches(K.pose_all(), K.pose(1, -2, 5))
    assert not key_matches(K.pose_all(), K.cmd(5))
    assert key_matches(K.alive_all(), K.alive(5)) and key_matches(K.alive_all(), K.alive_simworld())
    assert not key_matches(Keys("other").run_all(), K.tick())


@pytest.mark.parametrize("bad_run", ["", "a/b", "a*", "a b", "ä", None, 3])
def test_bad_run_ids(bad_run):
    with pytest.raises(ValueError):
        Keys(bad_run)


def test_builders_refuse_bad_ids():
    for bad in (-1, 1.0, True, "3"):
        with pytest.raises(ValueError):
            K.cmd(bad)
    with pytest.raises(ValueError):
        K.pose(1.5, 0, 1)


def test_parsers():
    assert keys.parse_pose_key(K.pose(-3, 4, 17)) == (-3, 4, 17)
    assert K.parse_pose_key(K.pose(-3, 4, 17)) == (-3, 4, 17)
    assert keys.robot_of(K.pose(0, 0, 7)) == 7
    assert keys.robot_of(K.cmd(8)) == 8
    assert keys.robot_of(K.alive(9)) == 9
    assert K.robot_of(K.report(10)) == 10
    assert keys.channel_of(K.tick()) == "tick"
    assert keys.run_of(K.ctl()) == "run_1-A"
    assert keys.parse_key(K.alive_simworld()) == ("alive", "simworld")


@pytest.mark.parametrize("bad", [
    "shoal/v1/r/pose/0/0",  # missing robot
    "shoal/v1/r/pose/0/0/1/x",  # extra chunk
    "shoal/v1/r/pose/a/0/1",  # non-int cell
    "shoal/v1/r/pose/0/0/07",  # non-canonical robot id (alias spoofing)
    "shoal/v1/r/pose/0/-0/7",
    "shoal/v1/r/pose/0/0/-7",
    "shoal/v2/r/cmd/1",  # other protocol version
    "swarm/v1/r/cmd/1",
    "shoal/v1/r/nope/1",
    "shoal/v1/r/ctl/1",
    "shoal/v1/r*/cmd/1",
    "",
])
def test_malformed_keys_raise_clear_error(bad):
    with pytest.raises(MalformedKey):
        keys.parse_key(bad)


def test_robot_of_rejects_keys_without_robot():
    with pytest.raises(MalformedKey, match="names no robot"):
        keys.robot_of(K.ctl())
    with pytest.raises(MalformedKey, match="names no robot"):
        keys.robot_of(K.alive_simworld())
    with pytest.raises(MalformedKey, match="not a pose key"):
        keys.parse_pose_key(K.cmd(1))
    with pytest.raises(MalformedKey, match="belongs to run"):
        Keys("other").robot_of(K.cmd(1))


# ------------------------------------------------------------------------------ spatial cells


def test_cell_of():
    g = CellGrid(2.5)
    assert g.cell_of(0.0, 0.0) == (0, 0)
    assert g.cell_of(2.49, 2.5) == (0, 1)
    assert g.cell_of(-0.01, -2.5) == (-1, -1)
    with pytest.raises(ValueError):
        g.cell_of(math.nan, 0.0)
    with pytest.raises(ValueError):
        CellGrid(0.0)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-500, 500), st.floats(-500, 500),
    st.floats(0.0, 40.0), st.floats(0.3, 20.0),
    st.floats(0.0, 1.0), st.floats(0.0, 2 * math.pi),
)
def test_cells_covering_covers_every_point_within_radius(x, y, r, c, u, theta):
    g = CellGrid(c)
    cells = set(g.cells_covering(x, y, r))
    # a point inside the closed disc (including its boundary: u = 1)
    rho = r * math.sqrt(u)
    px, py = x + rho * math.cos(theta), y + rho * math.sin(theta)
    assume(math.hypot(px - x, py - y) <= r)
    assert g.cell_of(px, py) in cells
    assert g.cell_of(x, y) in cells


@settings(max_examples=200, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(0.0, 40.0), st.floats(0.3, 20.0))
def test_cells_covering_returns_only_intersecting_cells(x, y, r, c):
    g = CellGrid(c)
    cells = g.cells_covering(x, y, r)
    assert len(cells) == len(set(cells))
    for i, j in cells:
        nx = min(max(x, i * c), (i + 1) * c)
        ny = min(max(y, j * c), (j + 1) * c)
        assert math.hypot(nx - x, ny - y) <= r * (1 + 1e-9) + 1e-6 * c


def _cells_one_by_one(g: CellGrid, x: float, y: float, r: float) -> list[tuple[int, int]]:
    """The per-cell float test ``CellGrid.cells_covering`` makes, cell by cell (the reference)."""
    c = g.cell_size_m
    r = r * (1 + 1e-12) + 1e-9 * c
    out = []
    for i in range(math.floor((x - r) / c), math.floor((x + r) / c) + 1):
        dx = i * c - x if x < i * c else (x - (i + 1) * c if x > (i + 1) * c else 0.0)
        for j in range(math.floor((y - r) / c), math.floor((y + r) / c) + 1):
            dy = j * c - y if y < j * c else (y - (j + 1) * c if y > (j + 1) * c else 0.0)
            if dy * dy <= r * r - dx * dx:
                out.append((i, j))
    return out


@settings(max_examples=400, deadline=None)
@given(st.integers(-40, 40), st.integers(-40, 40), st.sampled_from([0.0, 1e-12, -1e-12, 0.5, 0.25]),
       st.floats(0.0, 1.0), st.integers(0, 8), st.floats(0.0, 1.0), st.sampled_from([5.0, 25 / 6, 0.37, 7.3]))
def test_columns_covering_are_the_cells_tested_one_by_one(ix, iy, fy, fx, k, fr, c):
    """The column runs are exactly the cells the per-cell test admits, on and off cell edges
    and with radii of whole cells (where rows tie at the disc's rim)."""
    g = CellGrid(c)
    x, y = ix * c + fx * c * (k % 2), iy * c + fy * c
    for r in (k * c, k * c * fr, c * math.sqrt(2) * k):
        runs = g.columns_covering(x, y, r)
        assert all(lo <= hi for _i, lo, hi in runs)
        assert [(i, j) for i, lo, hi in runs for j in range(lo, hi + 1)] == _cells_one_by_one(g, x, y, r)
        assert g.cells_covering(x, y, r) == _cells_one_by_one(g, x, y, r)


def _fanout(radius_m, margin_m, grid, seed, layouts=30, n=50, side_m=200.0):
    rng = np.random.default_rng(seed)
    received = truly = 0
    for _ in range(layouts):
        pos = rng.uniform(0.0, side_m, (n, 2))
        cell = [grid.cell_of(float(px), float(py)) for px, py in pos]
        for i, (px, py) in enumerate(pos):
            sub = set(grid.cells_covering(float(px), float(py), radius_m + margin_m))
            d = np.hypot(pos[:, 0] - px, pos[:, 1] - py)
            truly += int((d <= radius_m).sum()) - 1
            received += sum(1 for j in range(n) if j != i and cell[j] in sub)
    return received / truly


@pytest.mark.parametrize("radius_m", [10.0, 20.0, 30.0])
def test_fanout_requirement_50_robots_200m(radius_m):
    """Downstream requirement: poses received per robot <= 1.5 x robots truly within R."""
    grid = CellGrid.for_comm_radius(radius_m)
    ratio = _fanout(radius_m, 0.05 * radius_m, grid, seed=int(radius_m))
    assert ratio <= 1.5
    assert keys.expected_fanout_ratio(radius_m, 0.05 * radius_m, grid.cell_size_m) <= 1.5
    # and the 3x3-block-of-R layout really is ~2.9x
    assert keys.expected_fanout_ratio(radius_m, 0.0, radius_m) > 1.5
