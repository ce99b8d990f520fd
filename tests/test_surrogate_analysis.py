"""experiments/surrogate_analysis.py (the paper's Figure 8): binning of the logged checks, and a short run whose
checked generations give finite rho and error curves."""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"))
import surrogate_analysis as sa  # noqa: E402


def test_binned_means_of_finite_values_per_frame_bin():
    frames = np.array([0, 5, 10, 15, 20, 39, 40])
    values = np.array([1.0, np.nan, 3.0, 5.0, np.nan, 7.0, 9.0])
    out = sa.binned(frames, values, np.array([0, 10, 20, 30, 40]))
    np.testing.assert_allclose(out, [1.0, 4.0, np.nan, 8.0])          # the last bin is closed: 39 and 40


def test_pevfa_surrogates_are_na_without_the_pevfa():
    config, why = sa.run_config("breakout", "pevfa_hstep", 10_000, 2)      # DQN: no PeVFA
    assert config is None and "n/a" in why and "'dqn'" in why
    config, _ = sa.run_config("trap-maze", "pevfa_hstep", 10_000, 2)       # SAC has one since session 36
    assert (config.learner.name, config.surrogate.source) == ("sac", "pevfa")
    config, hp = sa.run_config("point", "pevfa_buffer", 10_000, 2)
    assert (config.surrogate.source, config.surrogate.form) == ("pevfa", "buffer") and config.surrogate.check_every == 2


def test_short_run_gives_finite_checks(tmp_path):
    report = sa.main(["--envs", "point", "--surrogates", "critic_hstep", "--seeds", "0", "1", "--frames", "4000",
                      "--check-every", "1", "--bins", "4", "--no-plot", "--out", str(tmp_path)])
    rho = np.asarray(report["point"]["critic_hstep"]["surrogate_spearman"]["mean"], float)
    err = np.asarray(report["point"]["critic_hstep"]["surrogate_abs_error"]["mean"], float)
    assert np.isfinite(rho).any() and np.isfinite(err).any()
    assert np.all((rho[np.isfinite(rho)] >= -1) & (rho[np.isfinite(rho)] <= 1)) and (err[np.isfinite(err)] >= 0).all()
    assert os.path.exists(tmp_path / "surrogates.json")
