"""Pure-JAX environments behind one protocol (see ``envs.base``)."""
from envs.base import Env, EnvSpec, EnvState
from envs.registry import make, names, register

__all__ = ["Env", "EnvSpec", "EnvState", "make", "names", "register"]
