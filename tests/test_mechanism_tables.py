"""experiments/mechanism_tables.py (the paper's Tables 1-7): every cell is a valid jerl configuration with
exactly the cell's mechanisms, impossible cells say why, and a table averages normalised scores over tasks."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"))
import mechanism_tables as mt  # noqa: E402


def test_tables_have_the_papers_shape():
    shapes = {n: (len(rows), len(cols)) for n, (_, rows, cols) in mt.TABLES.items()}
    assert shapes == {1: (3, 4), 2: (2, 4), 3: (2, 4), 4: (4, 3), 5: (2, 4), 6: (2, 4), 7: (2, 4)}
    # EvoRainbow (parallel + shared + CEM + genetic + surrogate) sits in every table but the EA one (4)
    evo = frozenset({"parallel", "share", "cem", "genetic", "surrogate"})
    assert {n for n in mt.TABLES if evo in mt.table_cells(n).values()} == {1, 2, 3, 5, 6, 7}


@pytest.mark.parametrize("env", ["point", "trap-maze"])
def test_every_cell_is_valid_with_its_mechanisms_or_says_why(env):
    seen = set()
    for n in mt.TABLES:
        for tokens in mt.table_cells(n).values():
            if tokens in seen:
                continue
            seen.add(tokens)
            config, hp = mt.cell_config(env, tokens, frames=10_000)
            if config is None:
                assert hp.startswith("n/a") and (("ea_master" in tokens and ("share" in tokens or "cem" not in tokens))
                                                 or {"bga", "private"} <= tokens)
                continue
            mode = next(m for m in mt.MODES if m in tokens)
            assert config.interaction.mode == mode
            assert config.learner.architecture == ("shared" if "share" in tokens else "private")
            assert config.ea.name == mt.EAS[next(e for e in mt.EAS if e in tokens)]
            assert (config.surrogate.source == "critic") == ("surrogate" in tokens)
            assert config.interaction.soft_update == ("genetic" in tokens and mode != "ea_master")
            ref = mt.presets.make("evorainbow", env)[1]
            assert float(hp.cem.damp_init) == float(ref.cem.damp_init) and float(hp.theta) == float(ref.theta)
    assert len(seen) > 20


def test_average_and_markdown():
    cells = mt.table_cells(5)
    a = mt.cell_name(cells[("w/ genetic", "parallel+share+cem+surrogate")])
    b = mt.cell_name(cells[("w/o genetic", "parallel+share+cem+surrogate")])
    summaries = {"x": {a: {"final_normalised": 1.0, "auc_normalised": 0.5},
                       b: {"final_normalised": 0.5, "auc_normalised": 1.0}},
                 "y": {a: {"final_normalised": 0.6, "auc_normalised": 0.7}}}
    out = mt.average(summaries, cells, ["x", "y"])
    np.testing.assert_allclose([out[("w/ genetic", "parallel+share+cem+surrogate")][k] for k in ("final", "auc",
                                                                                               "tasks")], [0.8, 0.6, 2])
    np.testing.assert_allclose(out[("w/o genetic", "parallel+share+cem+surrogate")]["tasks"], 1)
    md = mt.markdown(5, out, {("w/ genetic", "rl_master+share+pdga+surrogate"): "n/a: because"})
    lines = {line.split("|")[1].strip(): line for line in md.splitlines() if line.startswith("| w")}
    assert "0.80 / 0.60" in lines["w/ genetic"] and "n/a" in lines["w/ genetic"]
    assert "0.50 / 1.00" in lines["w/o genetic"] and "not run" in lines["w/o genetic"]
