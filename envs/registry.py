"""``envs.make(name, **options)``: one place that knows every task by name."""
from __future__ import annotations

import re
from typing import Callable

from envs.base import Env

_REGISTRY: dict[str, Callable[..., Env]] = {}
_VERSIONS: dict[str, int] = {}


def register(name: str, version: int = 1):
    """``version``: raised when a task's dynamics or reward change, so that a run made on the old task is told
    apart (jerl.train records it in config.json and refuses to resume across it)."""
    def deco(factory: Callable[..., Env]):
        if name in _REGISTRY:
            raise ValueError(f"environment {name!r} is registered twice")
        _REGISTRY[name] = factory
        _VERSIONS[name] = int(version)
        return factory
    return deco


def version(name: str) -> int:
    """The task's version (1 unless it changed since runs were first made on it)."""
    _load_all()
    return _VERSIONS.get(name, 1)


def names() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def make(name: str, **options) -> Env:
    _load_all()
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}: env must be one of {', '.join(sorted(_REGISTRY))}")
    try:
        return _REGISTRY[name](**options)
    except TypeError as e:
        # A task's options are its constructor's keyword arguments; name the one it does not take.
        bad = re.search(r"unexpected keyword argument '(\w+)'", str(e))
        if bad and bad.group(1) in options:
            raise ValueError(f"env {name!r} has no option {bad.group(1)!r} (given: "
                             f"{', '.join(sorted(options))})") from None
        raise


def _load_all():
    # Importing the task modules registers them; heavy imports (brax, mujoco) stay lazy inside the factories, and
    # the Meta-World tasks need the metaworld package only when one is built (its XMLs), not to be listed.
    from envs import antmaze, classic, locomotion, maze, metaworld_port, minatar  # noqa: F401
