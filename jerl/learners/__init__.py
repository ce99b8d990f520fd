"""Gradient learners (the "RL" half of ERL). Each is init / train over explicit state, and offers the ERL step
what it needs from an RL agent:

    init(key, hp) -> state             state.shared, state.actor (a genome in the architecture's format)
    train(state, buffer, key, n, hp, heads, ea_active) -> (state, mean losses)   n: a traced update count
    explore(state, obs, key, hp, frames) -> actions     the RL actor's exploration policy (frames: RL frames so far)
    q_value(state, obs, action) -> [B]          the critic the fitness surrogate bootstraps with
    observe(state, explorer_returns) -> state   optional: told the explorers' returns after each rollout (CERL's
                                                portfolio allocates its explorers with it)

Learners are imported lazily so that a run pays only for its own."""
from __future__ import annotations

LEARNERS = ("td3", "sac", "dqn")


def make_learner(config, arch):
    if config.learner == "td3":
        from jerl.learners.td3 import TD3
        td3 = TD3(arch, tuple(config.critic_hidden), config.batch_size, use_pevfa=config.use_pevfa,
                  policy_guide=config.policy_guide)
        if config.portfolio_gammas:
            from jerl.learners.portfolio import Portfolio
            return Portfolio(td3, tuple(config.portfolio_gammas), config.num_envs)
        return td3
    if config.learner == "sac":
        from jerl.learners.sac import SAC
        return SAC(arch, tuple(config.critic_hidden), config.batch_size)
    if config.learner == "dqn":
        from jerl.learners.dqn import DQN
        if not arch.discrete or len(arch.obs_shape) != 3:
            raise ValueError(f"config.learner = 'dqn' needs image observations and discrete actions (MinAtar); "
                             f"got observation shape {arch.obs_shape or (arch.obs_size,)}, discrete={arch.discrete}")
        return DQN(arch.obs_shape, arch.action_size, arch.channels, arch.hidden[-1], config.batch_size,
                   private=arch.name == "private")
    raise ValueError(f"config.learner = {config.learner!r} is not allowed: learner must be one of {LEARNERS}")
