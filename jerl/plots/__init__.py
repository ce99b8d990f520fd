"""Pictures of runs.  matplotlib is an optional dependency (``pip install -e ".[plot]"``), imported lazily.

The names below are loaded on first use, so ``python -m jerl.plots.heatmap`` runs the module cleanly."""
__all__ = ["counts_heatmap", "draw_layout", "save_layout_picture", "visitation_heatmap", "write_docs_pictures"]


def __getattr__(name):
    if name in __all__:
        from jerl.plots import heatmap
        return getattr(heatmap, name)
    raise AttributeError(f"module 'jerl.plots' has no attribute {name!r}")
