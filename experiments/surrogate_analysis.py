"""The paper's Figure 8: how well each fitness surrogate ranks the population during training (Spearman's rho
against the real returns) and how far off it is (mean absolute error), for the four surrogates.

    python experiments/surrogate_analysis.py --envs ant trap-maze --seeds 0 1 2 \
        --out experiments/results/surrogates

Each run is EvoRainbow's preset for the task with one surrogate (critic_hstep, critic_buffer, pevfa_hstep,
pevfa_buffer) and ``surrogate_check_every``: in a checked generation that uses the surrogate, the population
also plays full episodes (uncounted, unstored) and the step logs rho and the error against them. The paper
measures the true fitness with 10 episodes per individual; jerl's check plays one (the population's own real
evaluation), which the docs say. PeVFA surrogates need the PeVFA, which jerl has for TD3 and (since session 36) SAC with
the shared architecture: on DQN tasks (MinAtar) they are reported as n/a.

Writes OUT/TASK/SURROGATE/ (run folders), OUT/surrogates.json (per task and surrogate: binned curves of rho
and error, mean and 95% band over seeds) and OUT/surrogates-TASK.png.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets, scores  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.logger import write_json  # noqa: E402
from jerl.train import train  # noqa: E402

SURROGATES = ("critic_hstep", "critic_buffer", "pevfa_hstep", "pevfa_buffer")      # source_form
QUANTITIES = {"surrogate_spearman": "Spearman rho", "surrogate_abs_error": "mean |surrogate - return|"}


def run_config(env: str, surrogate: str, frames: int, check_every: int, **overrides):
    """(Config, HParams) of one run, or (None, reason) when jerl has no such surrogate for the task."""
    config, hp = presets.make("evorainbow", env, surrogate=dict(check_every=check_every), frames=frames, **overrides)
    if surrogate.startswith("pevfa") and not config.learner.use_pevfa:
        return None, (f"n/a: {env}'s EvoRainbow preset has no PeVFA (learner {config.learner.name!r}: jerl's PeVFA "
                      "is TD3's and SAC's, with the shared architecture)")
    source, form = surrogate.split("_")
    config = config.replace(surrogate=dict(source=source, form=form))
    ERL(config)
    return config, hp


def binned(frames: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of the finite ``values`` whose ``frames`` fall in each [edges[i], edges[i+1]) (the last bin closed);
    NaN for a bin with none."""
    frames, values = np.asarray(frames, float), np.asarray(values, float)
    ok = np.isfinite(values)
    idx = np.clip(np.searchsorted(edges, frames[ok], side="right") - 1, 0, len(edges) - 2)
    sums = np.bincount(idx, values[ok], minlength=len(edges) - 1)
    counts = np.bincount(idx, minlength=len(edges) - 1)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _nanmean(x: np.ndarray) -> np.ndarray:
    """Mean over axis 0 of the finite entries; NaN where a column has none (without numpy's warning)."""
    ok = np.isfinite(x)
    return np.where(ok.any(axis=0), np.where(ok, x, 0.0).sum(axis=0) / np.maximum(ok.sum(axis=0), 1), np.nan)


def curves(run_dir: str, edges: np.ndarray, resamples: int = 1000) -> dict:
    """{quantity: {"per_seed": [seeds, bins], "mean": [bins], "lo", "hi"}} of a run folder; the band is a 95%
    percentile bootstrap over seeds of the bin means (seeds without a value in a bin left out)."""
    runs = scores.read_metrics(run_dir)
    rng = np.random.default_rng(0)
    out = {}
    for q in QUANTITIES:
        per_seed = np.stack([binned(cols["frames"], cols.get(q, np.full(len(cols["frames"]), np.nan)), edges)
                             for cols in runs.values()])
        n = per_seed.shape[0]
        boots = np.stack([_nanmean(per_seed[rng.integers(0, n, n)]) for _ in range(resamples)])
        ok = np.isfinite(boots)
        lo = np.array([np.percentile(b[m], 2.5) if m.any() else np.nan for b, m in zip(boots.T, ok.T)])
        hi = np.array([np.percentile(b[m], 97.5) if m.any() else np.nan for b, m in zip(boots.T, ok.T)])
        out[q] = {"per_seed": per_seed.tolist(), "mean": _nanmean(per_seed).tolist(), "lo": lo.tolist(),
                  "hi": hi.tolist()}
    return out


def plot(task: str, results: dict, centres: np.ndarray, path: str) -> str:
    from jerl.plots.curves import _pyplot
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(QUANTITIES), figsize=(9.0, 3.2), dpi=110)
    for ax, (q, label) in zip(axes, QUANTITIES.items()):
        for name, r in results.items():
            c = r[q]
            line, = ax.plot(centres, c["mean"], label=name, lw=1.5)
            ax.fill_between(centres, c["lo"], c["hi"], color=line.get_color(), alpha=0.2, lw=0)
        ax.set_xlabel("frames")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title(task)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "trap-maze"])
    p.add_argument("--surrogates", nargs="+", default=list(SURROGATES), choices=SURROGATES)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--check-every", type=int, default=5, help="check every K-th generation that uses the surrogate")
    p.add_argument("--bins", type=int, default=20, help="frame bins of the curves")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--out", default="experiments/results/surrogates")
    a = p.parse_args(argv)
    print("reproduce with: python experiments/surrogate_analysis.py " + " ".join(shlex.quote(x) for x in sys.argv[1:]),
          flush=True)
    edges = np.linspace(0, a.frames, a.bins + 1)
    centres = (edges[1:] + edges[:-1]) / 2
    report = {}
    for env in a.envs:
        report[env] = {}
        for s in a.surrogates:
            config, hp = run_config(env, s, a.frames, a.check_every)
            if config is None:
                report[env][s] = {"skipped": hp}
                continue
            d = os.path.join(a.out, env, s)
            if not os.path.exists(os.path.join(d, "final.json")):
                train(config, hp, a.seeds, out_dir=d, progress=False)
            report[env][s] = curves(d, edges)
        ran = {s: r for s, r in report[env].items() if "skipped" not in r}
        if ran and not a.no_plot:
            report[env]["plot"] = plot(env, ran, centres, os.path.join(a.out, f"surrogates-{env}.png"))
        for s, r in report[env].items():
            if isinstance(r, dict) and "skipped" in r:
                print(f"{env:>12} {s:<14} {r['skipped']}")
            elif isinstance(r, dict):
                rho = np.asarray(r["surrogate_spearman"]["mean"], float)
                err = np.asarray(r["surrogate_abs_error"]["mean"], float)
                print(f"{env:>12} {s:<14} rho (last half) {np.nanmean(rho[len(rho) // 2:]):6.3f} | "
                      f"|error| {np.nanmean(err[len(err) // 2:]):9.2f}")
    write_json(os.path.join(a.out, "surrogates.json"), {"frames_bins": edges.tolist(), "tasks": report})
    return report


if __name__ == "__main__":
    main()
