"""A refactor of the generation step changes no number: every preset's first generations on a tiny task match the
metrics pinned in tests/data/golden-metrics.json (made by ``python tests/golden.py --write``; see its docstring).

Integers and flags must match exactly. Floats must match to 1e-6 (relative): on the kind of CPU that pinned them (x86-64,
jax 0.10.2) they match bit for bit; a changed computation (another order of updates, another random draw, a dropped
term) moves them far more. Another kind of CPU rounds differently in its vector units, and a few generations amplify
that past 1e-6, so each CPU kind that runs the suite has its own pins where one was made
(``tests/data/golden-metrics-<vendor>-<family>-<model>.json``, ``python tests/golden.py --write --this-cpu``), and
``golden.load()`` falls back to ``golden-metrics.json`` (pinned 2026-12-18, CPU kind not recorded) elsewhere.

On a kind without its own pins only each case's first generations are compared, those on which every committed
kind's pins agree to 1e-6 (``golden.portable_generations``: 1 to 6 of 6 by case), at 1e-5, with a warning that
names the command to pin the kind. Checked out of sample (2026-12-24): the prefixes that the default and Intel
family 6 pins give are the same as with AMD family 26's added, and that AMD's run agrees with the default pins on
them to 1e-6.
"""
from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import golden  # noqa: E402

PINNED = golden.load()


def assert_same(got, want, where: str, rtol=golden.RTOL, atol=golden.ATOL):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, f"{where}: shape {got.shape}, pinned {want.shape}"
    if want.dtype.kind in "biu":
        np.testing.assert_array_equal(got, want, err_msg=where)
    else:
        np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, equal_nan=True, err_msg=where)


def test_every_preset_is_pinned():
    assert sorted(PINNED["cases"]) == sorted(golden.CASES)
    assert PINNED["generations"] == golden.GENERATIONS


@pytest.mark.parametrize("name", sorted(golden.CASES))
def test_metrics_match_the_pinned_run(name):
    got, want = golden.run_case(name), PINNED["cases"][name]
    assert sorted(got["metrics"]) == sorted(want["metrics"]), f"{name}: the metrics logged changed"
    if "portable_generations" in PINNED:
        # No pins for this CPU kind: hold it to the generations where every pinned kind agrees (the state at the
        # end of the run lies past them); pinning this kind makes the comparison whole.
        n = PINNED["portable_generations"][name]
        warnings.warn(f"no golden pins for this CPU kind ({golden.cpu_key() or 'unknown'}): {name} is compared on "
                      f"its first {n} of {golden.GENERATIONS} generations; `python tests/golden.py --write "
                      f"--this-cpu` pins this kind")
        for key in sorted(want["metrics"]):
            assert_same(got["metrics"][key][:n], want["metrics"][key][:n], f"{name}: metric {key}, generations "
                        f"0-{n - 1}", rtol=golden.PORTABLE_RTOL, atol=golden.PORTABLE_ATOL)
    else:
        for key in sorted(want["metrics"]):
            assert_same(got["metrics"][key], want["metrics"][key], f"{name}: metric {key}")
        for part in sorted(want["state"]):
            assert_same(got["state"][part], want["state"][part], f"{name}: state.{part} (sum, sum of squares)")
    # And what the numbers must show on their own (so a pinned run that trained nothing could not pass): frames
    # played, gradient updates made, and a finite RL test return (and critic loss, where the learner has one).
    m = got["metrics"]
    assert m["frames"][-1] > 0 and sum(m["n_updates"]) > 0, name
    for key in ("rl_test_return", "critic_loss"):
        if key in m:
            v = np.asarray(m[key], np.float64)
            assert (~np.isnan(v)).any() and np.isfinite(v[~np.isnan(v)]).all(), (name, key, v)


def test_the_comparison_catches_a_changed_number():
    case = PINNED["cases"]["td3-point"]
    key = next(k for k, v in sorted(case["metrics"].items())
               if np.asarray(v).dtype.kind == "f" and np.isfinite(np.asarray(v, np.float64)).any())
    moved = (np.asarray(case["metrics"][key], np.float64) * (1 + 1e-5) + 1e-6).tolist()
    with pytest.raises(AssertionError):
        assert_same(moved, case["metrics"][key], key)


def test_portable_generations_end_where_any_two_kinds_first_disagree():
    def pins(**cases):
        return {"generations": 3, "cases": {k: {"metrics": v} for k, v in cases.items()}}
    default = pins(a=dict(loss=[1.0, 2.0, 3.0], frames=[10, 20, 30]), b=dict(loss=[1.0, 2.0, 3.0], frames=[10, 20, 30]))
    kind_1 = pins(a=dict(loss=[1.0, 2.0 * (1 + 5e-7), 3.1], frames=[10, 20, 30]),    # rounding, then amplified
                  b=dict(loss=[1.0, 2.0, 3.0], frames=[10, 21, 30]))                # an episode a step longer
    kind_2 = pins(a=dict(loss=[1.0, 2.0, 3.0], frames=[10, 20, 30]), b=dict(loss=[float("nan"), 2.0, 3.0],
                                                                         frames=[10, 20, 30]))
    assert golden.portable_generations([default, kind_1]) == {"a": 2, "b": 1}
    assert golden.portable_generations([default, kind_1, kind_2]) == {"a": 2, "b": 0}
    assert golden.portable_generations([default]) == {"a": 3, "b": 3}


def test_the_comparison_on_a_kind_without_pins_still_catches_a_changed_number():
    # the looser tolerance of the portable prefix is still far below what a changed computation moves
    want = [0.5, 2.0]
    assert_same([0.5 * (1 + 5e-6), 2.0], want, "loss", rtol=golden.PORTABLE_RTOL, atol=golden.PORTABLE_ATOL)
    with pytest.raises(AssertionError):
        assert_same([0.5 * (1 + 1e-4), 2.0], want, "loss", rtol=golden.PORTABLE_RTOL, atol=golden.PORTABLE_ATOL)
