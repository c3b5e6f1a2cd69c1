"""``shoal bench brain`` writes both patch sizes' timings (values are not asserted: no wall clock)."""

import json

from coordinator.bench.brain import run_brain_bench


def test_brain_bench_writes_both_patch_sizes(tmp_path):
    result = run_brain_bench(tmp_path, ticks=15)
    data = json.loads((tmp_path / "brain.json").read_text())
    assert [r["patch"] for r in data["rows"]] == ["41x41", "71x71 (whole 70x70 world)"]
    for row in data["rows"]:
        assert row["ticks"] == 15 and row["median_ms"] > 0 and row["p99_ms"] >= row["median_ms"]
    assert result["rows"] == data["rows"]
