"""experiments/greedy_tests.py: a run's greedy tests per seed and over spans of frames, against a metrics.csv by hand."""
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from experiments.greedy_tests import main, parse_frames, per_seed, read_tests, report, spans  # noqa: E402

# Two seeds; the RL actor tested at 100, 250 and 400 frames (seed 1 skips 250), the champion once, and a row
# without a test (nan) that must be skipped.
CSV = """run,seed,frames,generation,rl_test_return,rl_test_distance,rl_test_success,champion_test_return
0,0,100,0,-9.0,9.0,0.0,nan
1,1,100,0,-7.0,7.0,0.0,-8.0
0,0,250,1,-5.0,5.0,0.0,nan
0,0,300,2,nan,nan,nan,nan
0,0,400,3,-6.0,0.5,1.0,nan
1,1,400,3,-3.0,3.0,0.0,nan
"""


@pytest.fixture
def run_dir(tmp_path):
    (tmp_path / "metrics.csv").write_text(CSV)
    return str(tmp_path)


def test_per_seed_figures_and_span_means_by_hand(run_dir):
    tests = read_tests(run_dir)
    assert sorted(tests) == ["champion", "rl"] and list(tests["champion"]) == [1]
    rl = per_seed(tests["rl"], under=6.0)
    assert rl[0] == {"seed": 0, "tests": 3, "first": -9.0, "best": -5.0, "last": -6.0, "last_frames": 400,
                     "successes": 1, "closest": 0.5, "first_under": 250}
    assert rl[1]["tests"] == 2 and rl[1]["first_under"] == 400 and rl[1]["successes"] == 0
    # (0, 200]: seed 0 -9, seed 1 -7 -> -8; (200, 400]: seed 0 mean(-5, -6) = -5.5, seed 1 -3 -> -4.25
    (early, late) = spans(tests["rl"], [0, 200, 400])
    assert (early["seeds"], early["return"], early["distance"]) == (2, -8.0, 8.0)
    assert late["return"] == pytest.approx(-4.25) and late["distance"] == pytest.approx((2.75 + 3.0) / 2)
    text = report(run_dir, [0, 200, 400], under=6.0)
    assert "| 0 | 3 | -9.0 | -5.0 | -6.0 (400) | 1 | 0.50 | 250 |" in text
    assert "| 200-400 | 2 | -4.2 | 2.88 |" in text and "champion's tests" in text


def test_a_landed_metrics_csv_gz_gives_the_same_tests(run_dir, tmp_path):
    import gzip
    landed = tmp_path / "landed"
    landed.mkdir()
    (landed / "metrics.csv.gz").write_bytes(gzip.compress(CSV.encode()))
    assert report(str(landed), [0, 200, 400], under=6.0) == report(run_dir, [0, 200, 400], under=6.0)
    (landed / "metrics.csv.gz").write_bytes(gzip.compress(b"run,seed,frames,rl_test_return\n0,0,10,nan\n"))
    with pytest.raises(ValueError, match="landed/metrics.csv.gz has no greedy test yet"):
        report(str(landed), [0, 10])


def test_a_task_without_distances_leaves_their_columns_out(tmp_path):
    (tmp_path / "metrics.csv").write_text("run,seed,frames,rl_test_return\n0,0,10,1.0\n0,0,20,3.0\n")
    text = report(str(tmp_path), [0, 10, 20], under=5.0)
    assert "closest" not in text and "distance" not in text and "| 0 | 2 | 1.0 | 3.0 | 3.0 (20) |" in text


def test_frames_suffixes_and_bad_input_named(run_dir, capsys):
    assert [parse_frames(x) for x in ("0", "100k", "1M", "1.5m", "864K")] == [0, 100_000, 1_000_000, 1_500_000,
                                                                                864_000]
    with pytest.raises(ValueError, match="frames '1q': expected a whole number"):
        parse_frames("1q")
    with pytest.raises(SystemExit):
        main([run_dir, "--spans", "200", "100"])
    assert "the edges must increase" in capsys.readouterr().err


def test_a_persistent_test_is_read_at_the_row_it_names(tmp_path):
    # Config.persistent_tests: the test begun at 100 frames ends on the row at 300 and says so in rl_test_frames;
    # greedy_tests and jerl.scores both put it at 100, where a synchronous test would have been logged.
    import numpy as np
    from jerl.scores import read_metrics
    (tmp_path / "metrics.csv").write_text(
        "run,seed,frames,generation,rl_test_return,rl_test_frames\n"
        "0,0,100,0,nan,nan\n0,0,200,1,nan,nan\n0,0,300,2,-4.0,100\n0,0,400,3,nan,nan\n")
    (t,) = read_tests(str(tmp_path))["rl"][0]
    assert t["frames"] == 100 and t["return"] == -4.0
    cols = read_metrics(str(tmp_path))[0]
    np.testing.assert_array_equal(cols["rl_test_return"], [-4.0, np.nan, np.nan, np.nan])
    (tmp_path / "metrics.csv").write_text(
        "run,seed,frames,generation,rl_test_return,rl_test_frames\n0,0,100,0,nan,nan\n0,0,300,2,-4.0,150\n")
    with pytest.raises(ValueError, match="rl_test_frames 150 on the row at 300 frames names no single row"):
        read_metrics(str(tmp_path))


def test_tensorboard_draws_a_persistent_test_at_the_row_it_tested(tmp_path):
    # The row at 300 frames carries the test begun at 100: its rl_test_* scalars go to step 100, the other
    # scalars stay at 300, and rl_test_frames itself is not drawn.
    import glob
    import struct
    from tensorboardX.proto.event_pb2 import Event
    from jerl.logger import RunLogger
    log = RunLogger(str(tmp_path))
    log.write_rows([{"run": 0, "seed": 0, "frames": 300, "generation": 2, "rl_test_return": -4.0,
                     "rl_test_frames": 100.0, "explore_return": -7.0}])
    log.close()
    steps = {}
    for path in glob.glob(str(tmp_path / "tb" / "events.out.tfevents.*")):
        data, i = open(path, "rb").read(), 0
        while i + 12 <= len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            event = Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                steps[v.tag] = event.step
    assert steps == {"run0/frames": 300, "run0/generation": 300, "run0/rl_test_return": 100,
                     "run0/explore_return": 300}
