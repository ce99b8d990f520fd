"""Scores on hand-computed numbers: step curves on a grid, final and area, normalisation, bootstrap bands."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from jerl import scores


def test_on_grid_holds_the_last_measurement_and_is_missing_before_the_first():
    got = scores.on_grid([10, 20, 40], [1.0, 2.0, 3.0], np.array([0, 10, 15, 20, 39, 40, 50]))
    np.testing.assert_array_equal(got, [np.nan, 1, 1, 2, 2, 3, np.nan])     # nothing is known past frame 40
    # an unmeasured generation (NaN) does not erase the previous measurement
    got = scores.on_grid([10, 20, 30], [1.0, np.nan, 3.0], np.array([25, 30]))
    np.testing.assert_array_equal(got, [1, 3])


def test_final_and_area_by_hand():
    final, auc = scores.final_and_auc(np.array([0.0, 2.0, 2.0]), np.array([0.0, 1.0, 2.0]))
    assert final == 2.0 and auc == pytest.approx((1.0 + 2.0) / 2.0)      # trapezoids 1 and 2 over a span of 2
    final, auc = scores.final_and_auc(np.array([np.nan, 2.0, 4.0]), np.array([0.0, 1.0, 2.0]))
    assert final == 4.0 and auc == pytest.approx(3.0)                    # missing start is not a zero
    final, auc = scores.final_and_auc(np.array([1.0, 2.0, np.nan]), np.array([0.0, 1.0, 2.0]))
    assert np.isnan(final) and np.isnan(auc)                             # the run never reached the end


def test_normalise_by_the_best_algorithm():
    assert scores.normalise({"a": 2.0, "b": 4.0, "c": float("nan")}) == pytest.approx(
        {"a": 0.5, "b": 1.0, "c": float("nan")}, nan_ok=True)
    assert all(np.isnan(v) for v in scores.normalise({"a": -3.0, "b": -1.0}).values())


def test_score_column_best_takes_the_better_policy():
    cols = {"rl_test_return": np.array([1.0, 5.0, 2.0]), "champion_test_return": np.array([np.nan, 3.0, 4.0])}
    np.testing.assert_array_equal(scores.score_column(cols, "best"), [1, 5, 4])
    np.testing.assert_array_equal(scores.score_column(cols, "rl"), [1, 5, 2])
    with pytest.raises(ValueError, match="metric must be one of"):
        scores.score_column(cols, "median")


def test_confidence_band_matches_the_normal_approximation_for_many_seeds():
    rng = np.random.default_rng(1)
    c = rng.normal(10.0, 2.0, size=(400, 3))
    mean, lo, hi = scores.confidence_band(c)
    np.testing.assert_allclose(mean, c.mean(0))
    half = 1.96 * c.std(0, ddof=1) / np.sqrt(400)
    np.testing.assert_allclose((hi - lo) / 2, half, rtol=0.15)
    assert np.all(lo < mean) and np.all(mean < hi)
    same = np.tile([[1.0, 2.0]], (5, 1))
    _, lo, hi = scores.confidence_band(same)
    np.testing.assert_array_equal(lo, hi)


def _write(path, seeds_rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, ["run", "seed", "frames", "rl_test_return", "champion_test_return"])
        w.writeheader()
        for r in seeds_rows:
            w.writerow(r)


def test_summarise_two_algorithms_from_metrics_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    # a: both seeds reach 10 at 50 frames and hold it; b: half as good
    rows = lambda scale: [{"run": s, "seed": s, "frames": f, "rl_test_return": scale * v,
                           "champion_test_return": "nan"}
                          for f, v in ((0, 0.0), (50, 10.0), (100, 10.0)) for s in (0, 1)]
    _write(a / "metrics.csv", rows(1.0))
    _write(b / "metrics.csv", rows(0.5))
    out = scores.summarise({"a": str(a), "b": str(b)}, frames=100, points=3)
    assert out["a"]["final"] == 10.0 and out["b"]["final"] == 5.0
    assert out["a"]["auc"] == pytest.approx((5 * 50 + 10 * 50) / 100)     # grid 0, 50, 100
    assert out["b"]["auc_normalised"] == pytest.approx(0.5) and out["a"]["final_normalised"] == 1.0
    assert out["a"]["seeds"] == 2
    assert "| a |" in scores.format_table([("t", k, v) for k, v in out.items()])
    # Both seeds end at the same value, so the interval of the final over seeds is that value.
    assert out["a"]["final_ci"] == [10.0, 10.0]
    assert "| 10.0 | [10.0, 10.0] |" in scores.format_table([("t", "a", out["a"])])


def test_a_landed_metrics_csv_gz_reads_as_its_metrics_csv_and_both_in_one_folder_is_refused(tmp_path):
    import gzip
    from jerl.logger import metrics_file, open_metrics
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    plain.mkdir(), packed.mkdir()
    _write(plain / "metrics.csv", [{"run": s, "seed": s, "frames": f, "rl_test_return": s + f / 10,
                                    "champion_test_return": "nan"} for f in (0, 50, 100) for s in (0, 1)])
    (packed / "metrics.csv.gz").write_bytes(gzip.compress((plain / "metrics.csv").read_bytes()))
    a, b = scores.read_metrics(str(plain)), scores.read_metrics(str(packed))
    assert sorted(a) == sorted(b) == [0, 1]
    for seed in a:
        assert sorted(a[seed]) == sorted(b[seed])
        for col in a[seed]:
            np.testing.assert_array_equal(a[seed][col], b[seed][col])
    np.testing.assert_array_equal(b[1]["rl_test_return"], [1.0, 6.0, 11.0])
    # a file path works as well as its folder
    np.testing.assert_array_equal(scores.read_metrics(str(packed / "metrics.csv.gz"))[1]["frames"], [0, 50, 100])
    assert metrics_file(str(packed)) == str(packed / "metrics.csv.gz") and metrics_file(str(tmp_path)) is None
    (packed / "metrics.csv").write_bytes((plain / "metrics.csv").read_bytes())
    with pytest.raises(ValueError, match=f"{packed} holds both metrics.csv and metrics.csv.gz"):
        scores.read_metrics(str(packed))
    with pytest.raises(FileNotFoundError, match="no metrics.csv or metrics.csv.gz"):
        scores.read_metrics(str(tmp_path))
    # a torn gzip (a copy cut short) is named, not a bare EOFError
    (packed / "metrics.csv").unlink()
    whole = (packed / "metrics.csv.gz").read_bytes()
    (packed / "metrics.csv.gz").write_bytes(whole[:len(whole) // 2])
    with pytest.raises(ValueError, match=f"{packed / 'metrics.csv.gz'}: not a whole gzip"):
        scores.read_metrics(str(packed))
    # named by the shared reader, so every tool that reads metrics (greedy_tests, queue_plan, chunk_costs) names it
    with pytest.raises(ValueError, match=f"{packed / 'metrics.csv.gz'}: not a whole gzip"):
        open_metrics(str(packed))


def test_final_interval_is_the_bootstrap_band_of_the_seed_mean_at_the_end(tmp_path):
    a = tmp_path / "a"
    a.mkdir()
    finals = {0: 4.0, 1: 6.0, 2: 11.0}
    _write(a / "metrics.csv", [{"run": s, "seed": s, "frames": f, "rl_test_return": v if f else 0.0,
                                "champion_test_return": "nan"} for f in (0, 100) for s, v in finals.items()])
    out = scores.summarise({"a": str(a)}, frames=100, points=3)["a"]
    lo, hi = out["final_ci"]
    # A bootstrap mean of three values lies between their smallest and largest; the band holds the mean (7).
    assert 4.0 <= lo < 7.0 < hi <= 11.0 and out["final"] == pytest.approx(7.0)
    mean, blo, bhi = scores.confidence_band(np.array([[0.0, 0.0, v] for v in finals.values()]))
    assert [blo[-1], bhi[-1]] == pytest.approx([lo, hi])


def test_score_column_can_score_success_rates_and_says_where_they_are_missing():
    cols = {"rl_test_return": np.array([1.0, 2.0]), "rl_test_success": np.array([0.0, 0.5]),
            "champion_test_success": np.array([np.nan, 0.9])}
    np.testing.assert_allclose(scores.score_column(cols, "best", "success"), [0.0, 0.9])
    np.testing.assert_allclose(scores.score_column(cols, "rl", "success"), [0.0, 0.5])
    with pytest.raises(ValueError, match="rl_test_success.*goal-reaching"):
        scores.score_column({"rl_test_return": np.array([1.0])}, "best", "success")
    with pytest.raises(ValueError, match="quantity"):
        scores.score_column(cols, "best", "distance")
