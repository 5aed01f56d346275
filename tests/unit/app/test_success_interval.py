"""The bench's success rates carry a 95 % Wilson interval (issue 13: honest statistics)."""

from __future__ import annotations

import pytest

from mmpa_bt.bench.paper_stats import wilson95


def test_wilson_interval_matches_the_textbook_values():
    # 30 of 30: the Wilson interval is [0.8865, 1.0] (n / (n + z^2) for the lower bound)
    low, high = wilson95(30, 30)
    assert low == pytest.approx(30 / (30 + 1.959964**2), abs=1e-4) and high == pytest.approx(1.0)
    # 15 of 30: symmetric about 0.5, [0.3315, 0.6685]
    low, high = wilson95(15, 30)
    assert low == pytest.approx(0.3315, abs=1e-3) and high == pytest.approx(0.6685, abs=1e-3)


def test_no_trials_has_no_interval_and_zero_successes_start_at_zero():
    assert wilson95(0, 0) is None
    low, high = wilson95(0, 10)
    assert low == pytest.approx(0.0, abs=1e-12) and 0.25 < high < 0.32
