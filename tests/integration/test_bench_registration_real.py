"""``mmpa bench registration --suite real``: four methods on real TUM pairs, figures, tables, calibration plot."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("open3d")

from mmpa_bt.bench.real_data import DATA_DIR, IPE_BINS, MOTION_BINS, SEQUENCES  # noqa: E402
from mmpa_bt.bench.reg_real import METHODS  # noqa: E402
from mmpa_bt.bench.registration import BenchSettings, run_bench  # noqa: E402

pytestmark = pytest.mark.slow

SEQUENCE = "fr1_desk"


def _rate(v: float | None) -> bool:
    return v is not None and 0.0 <= v <= 1.0


@pytest.mark.skipif(not (DATA_DIR / SEQUENCES[SEQUENCE].folder / "associations.txt").is_file(),
                    reason="TUM fr1/desk not in ../shared/data")
def test_quick_real_suite_on_one_sequence(tmp_path: Path) -> None:
    lines: list[str] = []
    settings = BenchSettings(real_per_bin=1, real_sequences=(SEQUENCE,))
    results = run_bench(["real"], tmp_path, settings, progress=lines.append)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["real"] == results["real"]              # JSON-serialisable as it is (no numpy types)
    real = on_disk["real"]
    assert set(real) == {SEQUENCE, "pooled", "calibration", "definitions"}
    seq = real[SEQUENCE]
    n = seq["ours"]["pairs"]
    assert n > 0 and len(lines) == n == len(seq["rows"])
    for m in METHODS:
        s = seq[m]
        assert s["pairs"] == n
        for key in ("success_rate", "silent_wrong", "refused"):
            assert _rate(s[key]), (m, key, s)
        assert s["median_s"] > 0
        assert set(s["by_bin"]) == set(MOTION_BINS)
        assert sum(b["pairs"] for b in s["by_bin"].values()) == n
        assert s["ipe_like"]["pairs"] == sum(s["by_bin"][b]["pairs"] for b in IPE_BINS)
    assert seq["reference"]["refused"] == 0.0           # the reference always claims
    assert _rate(seq["verdict_agreement"])
    assert seq["ours"]["estimates"] > 0 and seq["ours"]["E_t_median"] < 0.05   # desk pairs: ~1 cm on the baseline
    fl = seq["floor"]
    assert 0 <= fl["pairs"] <= fl["of"] <= n
    sp = seq["speed"]
    assert sp["prepare_s"] > 0 and sp["targets"] >= 1
    k2 = [r["ours_k2"] for r in seq["rows"] if r["ours"]["converged"]]
    assert all(r["ours_k2"] is None for r in seq["rows"] if not r["ours"]["converged"])
    if k2:   # IPE's second iteration: guessed from the first estimate, it converges where the first did
        assert sp["ours_k2"]["ipe_like_pairs"] == sum(r["bin"] in IPE_BINS for r in seq["rows"] if r["ours"]["converged"])
        assert all(r["converged"] for r in k2), [r["failure"] for r in k2]
    row = seq["rows"][0]
    assert set(row) >= {"pair", "bin", "angle_deg", "translation_m", "ours_vs_reference", *METHODS}
    assert set(row["ours"]) >= {"E_t", "E_R", "converged", "failure", "seconds", "raw_t_m", "bound_t_m", "bound_R",
                                "color_shift_px"}
    shifts = [r[m]["color_shift_px"] for r in seq["rows"] for m in ("ours", "ours_cloud", "ours_init")]
    assert all(v is None or (len(v) == 2 and all(isinstance(x, float) for x in v)) for v in shifts)
    cal = real["calibration"]["by_sequence"][SEQUENCE]
    assert cal["k_t"] is None and cal["n_fit_t"] == 0       # leave-one-out: no other sequence to fit on
    assert cal["within_bound_t"] is None or _rate(cal["within_bound_t"])
    po = real["pooled"]         # one sequence: the pooled figures are its own
    assert po["pairs"] == n and po["verdict_agreement"] == seq["verdict_agreement"]
    assert po["silent_wrong_n"]["ours"] == seq["ours"]["silent_wrong_n"]
    assert po["ours_k2_ipe_like_pairs"] == sp["ours_k2"]["ipe_like_pairs"]
    tables = (tmp_path / "tables.md").read_text()
    assert f"### {SEQUENCE}" in tables and "| ours_cloud |" in tables and "CC BY 4.0" in tables
    assert (tmp_path / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_real_suite_rejects_an_unknown_sequence(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown or no sequences"):
        run_bench(["real"], tmp_path, BenchSettings(real_per_bin=1, real_sequences=("moon",)), progress=lambda _: None)
