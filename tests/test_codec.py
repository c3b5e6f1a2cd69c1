"""wire.codec: bit-exact round trips of every registered message, and every rejection reason."""

from __future__ import annotations

import logging
import math
import struct

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire import messages as m
from wire.codec import REASONS, RejectCounter, WireError, decode, encode
from wire.keys import Keys

K = Keys("t")

# ------------------------------------------------------------- strategies from the declared domains

_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)


def _strategy(dom):
    if isinstance(dom, m.Int):
        return st.integers(dom.lo, dom.hi)
    if isinstance(dom, m.Float):
        return st.floats(dom.lo, dom.hi, allow_nan=False, allow_infinity=False)
    if isinstance(dom, m.Bool):
        return st.booleans()
    if isinstance(dom, m.Str):
        if dom.choices:
            return st.sampled_from(sorted(dom.choices))
        return _text.filter(lambda s: len(s) <= dom.max_len)
    if isinstance(dom, m.Bytes):
        return st.binary(max_size=min(dom.max_len, 300))
    if isinstance(dom, m.IntList):
        item = st.integers(dom.item.lo, dom.item.hi)
        if dom.even:
            return st.lists(st.tuples(item, item), max_size=10).map(lambda ps: tuple(v for p in ps for v in p))
        return st.lists(item, max_size=min(dom.max_len, 20)).map(tuple)
    if isinstance(dom, m.RecordList):
        return st.lists(_record(dom.record), max_size=5).map(tuple)
    if isinstance(dom, m.Dict):
        return st.dictionaries(_text.filter(lambda s: len(s) <= dom.key_max_len),
                               st.one_of(*[_strategy(v) for v in dom.values]), max_size=6)
    raise AssertionError(dom)


def _record(cls):
    return st.builds(cls, *[_strategy(f.domain) for f in cls.WIRE_FIELDS])


any_message = st.one_of(*[_record(cls) for cls in m.REGISTRY.values()])


def _float_bits(msg):
    """Every float in a message, as its IEEE-754 bit pattern (so -0.0 != 0.0)."""
    out = []

    def walk(v):
        if type(v) is float:
            out.append(struct.pack("<d", v))
        elif isinstance(v, (tuple, list)):
            for x in v:
                walk(x)
        elif isinstance(v, dict):
            for k in sorted(v):
                walk(v[k])
        elif hasattr(v, "WIRE_FIELDS"):
            for f in v.WIRE_FIELDS:
                walk(getattr(v, f.name))

    walk(msg)
    return out


@settings(max_examples=500, deadline=None)
@given(any_message)
def test_round_trip_is_bit_exact(msg):
    data = encode(msg)
    back = decode(data)
    assert back == msg
    assert type(back) is type(msg)
    assert _float_bits(back) == _float_bits(msg)
    assert encode(back) == data


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6))
def test_floats_are_float64_on_the_wire(x):
    b = m.Beacon(1, 2, x, -x, 0.0, 0, -1, False)
    back = decode(encode(b), K.pose(0, 0, 1))
    assert struct.pack("<d", back.x_m) == struct.pack("<d", x)
    assert struct.pack("<d", back.y_m) == struct.pack("<d", -x)


def test_lists_accepted_on_construction_and_decoded_as_tuples():
    s = m.Sense(3, 1, 0.5, 1.0, 2.0, 0.0, [1, 2, 3, 4], [m.Target(1, 2.0, 3.0, True)], [1, 2], True)
    back = decode(encode(s), K.sense(3))
    assert back.obstacle_cells == (1, 2, 3, 4) and back.in_range == (1, 2)
    assert back.targets == (m.Target(1, 2.0, 3.0, True),)
    assert back.bodies == ()  # none sensed: the default
    s = m.Sense(3, 1, 0.5, 1.0, 2.0, 0.0, [], [], [], True, [m.Body(5, 4.0, 2.5, -1.0)])
    assert decode(encode(s), K.sense(3)).bodies == (m.Body(5, 4.0, 2.5, -1.0),)


def test_every_message_type_has_unique_tag_and_a_tick():
    tags = [cls.WIRE_TAG for cls in m.ALL_MESSAGES]
    assert len(set(tags)) == len(tags)
    for cls in m.ALL_MESSAGES:
        assert "tick" in [f.name for f in cls.WIRE_FIELDS]


# ------------------------------------------------------------------------------- rejections


def _raw(*items):
    return msgpack.packb(list(items), use_bin_type=True)


BEACON = m.Beacon(sender=4, tick=10, x_m=1.0, y_m=2.0, heading_rad=0.5, epoch=1, group=0, is_pilot=False, gossip=b"g")
B_FIELDS = [4, 10, 1.0, 2.0, 0.5, 1, 0, False, -1, -1, -1, 0.0, 0.0, b"g", 0, 0.0]
POSE4 = K.pose(0, 0, 4)


def _beacon(**changes):
    f = dict(zip([s.name for s in m.Beacon.WIRE_FIELDS], B_FIELDS))
    f.update(changes)
    return _raw(1, m.Beacon.WIRE_VERSION, *f.values())


CASES = [
    # reason, payload, key, decode kwargs
    ("too_large", b"\x00" * (m.MAX_PAYLOAD_BYTES + 1), POSE4, {}),
    ("too_large", _beacon(gossip=b"x" * (m.MAX_GOSSIP_BYTES + 1)), POSE4, {}),
    ("malformed", b"\xc1", POSE4, {}),  # never-used msgpack byte
    ("malformed", b"", POSE4, {}),
    ("malformed", encode(BEACON) + b"\x00", POSE4, {}),  # trailing bytes
    ("malformed", msgpack.packb({"tag": 1}), POSE4, {}),  # not an array
    ("malformed", _raw(1), POSE4, {}),
    ("malformed", _raw("1", 1), POSE4, {}),
    ("malformed", _raw(4, 1, b"\xff\xfe", 0, {}).replace(b"\xc4\x02", b"\xa2"), K.ctl(), {}),  # bad UTF-8
    ("malformed", msgpack.packb([1, 1, msgpack.ExtType(5, b"x")]), POSE4, {}),
    ("unknown_tag", _raw(999, 1, 1, 2), POSE4, {}),
    ("unknown_version", _raw(1, 99, *B_FIELDS), POSE4, {}),
    ("unknown_version", _raw(1, 1, *B_FIELDS[:-1]), POSE4, {}),  # a version-1 beacon (no speed)
    ("unexpected_kind", encode(BEACON), POSE4, {"expect": m.Cmd}),
    ("bad_key", encode(BEACON), "shoal/v1/t/pose/0/0/x", {}),
    ("wrong_channel", encode(BEACON), K.cmd(4), {}),
    ("missing_field", _raw(1, m.Beacon.WIRE_VERSION, *B_FIELDS[:-1]), POSE4, {}),
    ("extra_field", _raw(1, m.Beacon.WIRE_VERSION, *B_FIELDS, 0), POSE4, {}),
    ("bad_type", _beacon(x_m=1), POSE4, {}),  # int where float is declared
    ("bad_type", _beacon(tick=10.0), POSE4, {}),
    ("bad_type", _beacon(is_pilot=1), POSE4, {}),
    ("bad_type", _beacon(epoch=True), POSE4, {}),  # bool is not an int
    ("bad_type", _beacon(gossip="text"), POSE4, {}),
    ("bad_type", _raw(4, 1, "stop", 0, {"a": [1]}), K.ctl(), {}),
    ("nan", _beacon(x_m=math.nan), POSE4, {}),
    ("nan", _beacon(heading_rad=math.inf), POSE4, {}),
    ("nan", _raw(3, 1, 4, 1, 0.0, -math.inf, 0, 0, False, -1, -1), K.cmd(4), {}),
    ("range", _beacon(x_m=1e7), POSE4, {}),
    ("range", _beacon(heading_rad=7.0), POSE4, {}),
    ("range", _raw(3, 1, 4, 1, 0.0, -0.5, 0, 0, False, -1, -1), K.cmd(4), {}),  # negative speed
    ("range", _raw(4, 1, "explode", 0, {}), K.ctl(), {}),  # kind outside the fixed set
    ("range", _raw(5, 1, 4, 1, {"rx": -1}), K.report(4), {}),
    ("shape", _raw(2, m.Sense.WIRE_VERSION, 4, 1, 0.0, 0.0, 0.0, 0.0, (1, 2, 3), (), (), True, ()), K.sense(4), {}),
    ("missing_field", _raw(2, m.Sense.WIRE_VERSION, 4, 1, 0.0, 0.0, 0.0, 0.0, (), (), (), True, ((1, 2.0, 3.0),)),
     K.sense(4), {}),  # a body without its heading
    ("unknown_version", _raw(2, 1, 4, 1, 0.0, 0.0, 0.0, 0.0, (), (), (), True), K.sense(4), {}),  # no bodies
    ("spoofed_sender", encode(BEACON), K.pose(0, 0, 5), {}),
    ("spoofed_sender", encode(m.Cmd(4, 1, 0.0, 1.0, 0, 0, False, -1, -1)), K.cmd(3), {}),
    ("spoofed_sender", encode(m.Sense(4, 1, 0.0, 0.0, 0.0, 0.0, (), (), (), True)), K.sense(3), {}),
    ("stale_tick", encode(BEACON), POSE4, {"tick_window": (11, 20)}),
    ("future_tick", encode(BEACON), POSE4, {"tick_window": (0, 9)}),
]


@pytest.mark.parametrize("reason,payload,key,kw", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_each_rejection_reason(reason, payload, key, kw):
    with pytest.raises(WireError) as ei:
        decode(payload, key, **kw)
    assert ei.value.reason == reason
    c = RejectCounter("t")
    assert c.decode(payload, key, **kw) is None  # never raises
    assert c.counts == {reason: 1} and c.accepted == 0


def test_every_declared_reason_is_produced_by_a_case():
    assert {c[0] for c in CASES} == set(REASONS)


def test_good_payload_passes_the_guard():
    c = RejectCounter("t")
    assert c.decode(encode(BEACON), POSE4, tick_window=(10, 10)) == BEACON
    assert c.accepted == 1 and c.counts == {}


def test_counter_counts_and_logs_only_the_first_few(caplog):
    c = RejectCounter("robot7", log_first=2)
    with caplog.at_level(logging.WARNING, logger="shoal.wire"):
        for _ in range(5):
            assert c.decode(b"\xc1", POSE4) is None
        for _ in range(3):
            assert c.decode(encode(BEACON), K.pose(0, 0, 9)) is None
        assert c.decode(object(), POSE4) is None  # not even bytes
    assert c.counts == {"malformed": 6, "spoofed_sender": 3}
    assert c.rejected == 9
    logged = [r for r in caplog.records if r.name == "shoal.wire"]
    assert len(logged) == 4  # two per reason
    assert "robot7" in logged[0].getMessage()
    snap = c.snapshot()
    assert snap["rx_reject_malformed"] == 6 and snap["rx_ok"] == 0


def test_decode_all_filters_bad_items():
    c = RejectCounter()
    good = encode(BEACON)
    out = c.decode_all([(POSE4, good), (POSE4, b"junk"), (K.pose(1, 1, 4), good)], expect=m.Beacon)
    assert [k for k, _ in out] == [POSE4, K.pose(1, 1, 4)]
    assert c.counts == {"malformed": 1}


@pytest.mark.parametrize("bad,reason", [
    (m.Beacon(1, 2, math.nan, 0.0, 0.0, 0, 0, False), "nan"),
    (m.Beacon(1, 2, 0.0, 0.0, 0.0, -2, 0, False), "range"),
    (m.Beacon(1, -2, 0.0, 0.0, 0.0, 0, 0, False), "range"),
    (m.Beacon(1, 2, "0", 0.0, 0.0, 0, 0, False), "bad_type"),
    (m.Beacon(1, 2, 0.0, 0.0, 0.0, 0, 0, False, gossip=b"x" * (m.MAX_GOSSIP_BYTES + 1)), "too_large"),
    (m.Cmd(1, 2, 0.0, -1.0, 0, 0, False, -1, -1), "range"),
    (m.Control("boom", 0, {}), "range"),
    (m.Control("fault", 0, {"robot": True}), "bad_type"),
    (m.Control("fault", 0, {"s": "\ud800"}), "bad_type"),
    (m.Sense(1, 1, 0.0, 0.0, 0.0, 0.0, [1], [], [], True), "shape"),
])
def test_encode_refuses_invalid_messages(bad, reason):
    with pytest.raises(WireError) as ei:
        encode(bad)
    assert ei.value.reason == reason


def test_encode_coerces_ints_for_float_fields():
    b = m.Beacon(1, 2, 3, 4, 0, 0, 0, False)
    back = decode(encode(b))
    assert type(back.x_m) is float and back.x_m == 3.0


def test_encode_refuses_unregistered_objects():
    with pytest.raises(WireError) as ei:
        encode(object())
    assert ei.value.reason == "unknown_tag"


def test_control_and_report_examples():
    c = m.Control("partition", 5, {"side_a": "0,1,2", "at_s": 1.5, "robot": 3})
    assert decode(encode(c), K.ctl()) == c
    r = m.Report(2, 9, {"tx_beacon": 10, "rx_reject_nan": 0})
    assert decode(encode(r), K.report(2), expect=(m.Report, m.Control)) == r
    t = m.TickEvent(3, 0.3, (0, 1, 2), 1)
    assert decode(encode(t), K.tick()) == t


def _retained_after_receiving(n: int) -> int:
    """Bytes a robot process keeps after receiving ``n`` distinct beacons the way ``agent.node``
    takes one (``decode`` on its pose key, then ``parse_payload`` of its gossip), each with a
    census record in its gossip, from 50 senders roaming over cells; the caches start empty."""
    import tracemalloc

    from agent.core.gossip.census import MemberRecord
    from agent.core.gossip.payload import GossipPayload, encode_payload, parse_payload
    from wire import codec, keys

    k = Keys("soak")
    for cache in (codec._content, parse_payload, keys._parse_key):
        cache.cache_clear()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for i in range(n):
            sender, tick = i % 50, i // 50
            rec = MemberRecord(robot=sender, version=tick, nbrs=tuple(j for j in range(12) if j != sender),
                               snap_tick=tick, x_m=1.0 * sender, y_m=2.0)
            blob = encode_payload(GossipPayload(digest=i, records=(rec,), epoch=None,
                                                beats=tuple((s, tick % 100) for s in range(5))))
            b = m.Beacon(sender=sender, tick=tick, x_m=float(tick % 200), y_m=float(sender), heading_rad=0.5,
                         epoch=3, group=1, is_pilot=False, gossip=blob)
            key = k.pose(tick // 4, sender, sender)  # a new cell every 4 ticks
            got = decode(encode(b), key, expect=m.Beacon, tick_window=(tick - 1, tick + 1))
            parse_payload(got.gossip)
            del rec, blob, b, got
        return tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()


def test_decoding_caches_stay_small_however_many_distinct_beacons_arrive():
    """Every beacon a robot hears is a new payload (its tick) with a gossip blob, on a pose key
    that changes with its sender's cell. What the decode caches keep must stay a small, fixed
    amount: the soak's robots grew ~10 MB while caches of 4096-8192 entries filled (zenoh.md
    section 13)."""
    half, full = _retained_after_receiving(3000), _retained_after_receiving(6000)
    # caches of 4096-8192 entries: 5.5 MB after 3000 beacons, 7.7 MB after 6000, and growing
    assert full < 3.5 * 2**20, f"{full / 2**20:.1f} MB kept after 6000 distinct beacons"
    assert full < half + 2**19, f"{half / 2**20:.1f} -> {full / 2**20:.1f} MB: still filling after 3000 beacons"
