"""The tick-period bench's figures: the probe's timings and their summary."""

from __future__ import annotations

import pytest

from mmpa_bt.bench.monitor import TickProbe, summary_ms


def test_probe_times_each_tick_and_the_periods_between(monkeypatch) -> None:
    import mmpa_bt.bench.monitor as bench

    clock = iter([1.0, 1.002, 1.012, 1.015, 1.030, 1.031])
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(clock))
    probe = TickProbe()
    for _ in range(3):
        probe.pre(None)
        probe.post(None)
    assert probe.works == pytest.approx([0.002, 0.003, 0.001])
    assert probe.periods() == pytest.approx([0.012, 0.018])


def test_summary_in_milliseconds() -> None:
    s = summary_ms([0.010, 0.011, 0.012, 0.100])
    assert s["n"] == 4 and s["median"] == pytest.approx(11.5) and s["max"] == pytest.approx(100.0)
    assert s["p95"] > s["median"] and s["mean"] == pytest.approx(33.25)
    assert summary_ms([]) == {"n": 0}
