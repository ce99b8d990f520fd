"""Learning curves as the paper draws them: the mean over seeds with a 95% band, one line per algorithm."""
from __future__ import annotations


def _pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:      # plotting is an optional extra
        raise ImportError("plots need matplotlib: pip install 'jerl[plot]'") from e
    return plt


def plot_curves(summary: dict, path: str, title: str = "", ylabel: str = "return") -> str:
    """``summary``: ``jerl.scores.summarise`` output ({algorithm: {"curve": {frames, mean, lo, hi}, ...}}).
    Writes a PNG to ``path`` and returns it."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=110)
    for name, entry in summary.items():
        c = entry["curve"]
        line, = ax.plot(c["frames"], c["mean"], label=f"{name} ({entry['seeds']} seeds)", lw=1.6)
        ax.fill_between(c["frames"], c["lo"], c["hi"], color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("frames")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
