"""Checks of the options several tasks take, in one leaf module that imports nothing of ``envs``: a task module
imports these, never a sibling task module, so the task modules do not import one another for them.
Checked when a task is built, not in ``EnvSpec``, so a bad option fails with its name before anything heavy
loads."""
from __future__ import annotations

import numbers

# Brax's physics backends (MJX is the one the paper's runs use; the others are Brax's own pipelines).
BACKENDS = ("mjx", "positional", "generalized", "spring")


def check_episode_length(episode_length) -> int:
    if isinstance(episode_length, bool) or not isinstance(episode_length, numbers.Integral) or episode_length < 1:
        raise ValueError(f"episode_length must be an integer >= 1, got {episode_length!r}")
    return int(episode_length)


def check_backend(backend: str, allowed=BACKENDS) -> str:
    if backend not in allowed:
        raise ValueError(f"backend must be one of {', '.join(allowed)}, got {backend!r}")
    return backend
