"""The paper's algorithms as short compositions of mechanisms, and its per-task settings as data.

A preset is ``(Config fields, HParams overrides)``: the fields as ``Config.replace`` takes them (a component as a
dict of its own fields). Per-task numbers come from the authors' release
(``evorainbow-spec.md``): pop 5, H 200, sigma_init 1e-3, damp_limit 1e-5; the paper's Tables 8 and 9 for the
mazes, MinAtar and Meta-World.
"""
from __future__ import annotations

from jerl.component import Component
from jerl.config import Config, HParams, replace_hparams

# task -> (theta = P(real evaluation), noise magnitude = initial damp, tau_EA) of EvoRainbow
EVORAINBOW_TASKS = {
    "ant": (0.2, 1e-4, 0.1),
    "swimmer": (0.4, 1e-3, 0.3),
    "walker2d": (0.6, 1e-1, 0.1),
    "humanoid": (0.8, 1e-2, 0.1),   # the release's theta (its README: "theta 0.8 in Humanoid"); Table 8 prints p 0.2
    # Table 8 (the point mazes never use the surrogate: p = 1; Ant Maze does)
    "trap-maze": (1.0, 1e-5, 0.6),
    "wall-task": (1.0, 1e-3, 1.0),
    "large-maze": (1.0, 1e-1, 0.6),
    "ant-maze": (0.6, 1e-1, 0.6),
    "freeway": (0.2, 1e-2, 0.1),
    "space-invaders": (0.4, 1e-2, 0.1),
    "breakout": (0.4, 1e-3, 0.1),
    "asterix": (0.8, 1e-2, 0.3),
    "metaworld-plate-slide": (0.2, 1e-2, 0.1),
    "metaworld-peg-unplug-side": (0.8, 1e-2, 0.3),
    "metaworld-coffee-push": (0.2, 1e-4, 0.3),
    "metaworld-push-back": (0.2, 1e-4, 1.0),
    "metaworld-soccer": (0.2, 1e-2, 0.3),
    "metaworld-peg-insert-side": (0.8, 1e-1, 0.1),
    "metaworld-sweep-into": (0.8, 1e-1, 0.1),
    "metaworld-button-press-topdown": (0.8, 1e-3, 0.1),
}
# task -> (noise magnitude, tau_EA[, gamma]) of EvoRainbow-Exp (theta = 1: never the surrogate)
EVORAINBOW_EXP_TASKS = {
    "ant": (1e-3, 0.1),
    "swimmer": (1e-3, 0.1, 0.999),
    "walker2d": (1e-3, 0.1),
    "humanoid": (1e-1, 0.0),
    # Table 9
    "trap-maze": (1e-1, 0.0),
    "wall-task": (1e-2, 0.1),
    "large-maze": (1e-1, 0.3),
    "ant-maze": (1e-1, 0.0),
    "freeway": (1e-4, 0.0),
    "space-invaders": (1e-2, 0.3),
    "breakout": (1e-3, 0.3),
    "asterix": (1e-3, 0.1),
    "metaworld-plate-slide": (1e-1, 0.1),
    "metaworld-peg-unplug-side": (1e-4, 1.0),
    "metaworld-coffee-push": (1e-5, 1.0),
    "metaworld-push-back": (1e-5, 0.3),
    "metaworld-soccer": (1e-3, 1.0),
    "metaworld-peg-insert-side": (1e-3, 0.1),
    "metaworld-sweep-into": (1e-2, 1.0),
    "metaworld-button-press-topdown": (1e-2, 0.1),
}
# Tasks the paper does not cover get the middle of its grids.
DEFAULT_EVORAINBOW = (0.5, 1e-3, 0.1)
DEFAULT_EVORAINBOW_EXP = (1e-3, 0.1)

# The exploration tasks: SAC is the RL part (the paper's Section 4), the RL actor is injected every 10 generations
# (the release's setting for non-standard tasks), H = a fifth of the episode. Networks 256-256, batch 256 and
# jerl.learners.sac's defaults (Haarnoja et al.'s: lr 3e-4, initial temperature 1, targets every update) are
# jerl's choice, NOT the paper's: its Appendix E names pytorch_sac (github.com/denisyarats/pytorch_sac), whose
# config/agent/sac.yaml has 1024-1024 ReLU networks, batch 1024, lr 1e-4, initial temperature 0.1 and the critic
# target every 2 updates. Adopting those would change every maze and Meta-World run (an open question in
# experiments/campaign.md, section 2).
MAZE_TASKS = {
    "trap-maze": dict(surrogate=dict(horizon=120)),
    "wall-task": dict(surrogate=dict(horizon=80)),
    "large-maze": dict(surrogate=dict(horizon=160)),
    "ant-maze": dict(surrogate=dict(horizon=200)),
}
MAZE_DEFAULTS = dict(learner=dict(name="sac", hidden=(256, 256), critic_hidden=(256, 256), batch_size=256),
                     interaction=dict(inject_every=10))

# Meta-World (the paper's manipulation tasks, episodes of 500 steps): SAC is the RL part as on the mazes (the
# paper's Section 4), with the same injection period, networks and H = a fifth of the episode.
MANIPULATION_TASKS = tuple(t for t in EVORAINBOW_TASKS if t.startswith("metaworld-"))
MANIPULATION_DEFAULTS = dict(MAZE_DEFAULTS, surrogate=dict(horizon=100))

# MinAtar: DQN is the RL part (MinAtar's reference network: the conv torso + 128 units is the shared
# representation, a genome is the Q head), injection every 10 generations, the reference DQN's batch, warm-up and
# epsilon schedule (jerl.learners.dqn); the buffer holds ERL's 1M rows.
MINATAR_TASKS = ("breakout", "asterix", "freeway", "space-invaders")
MINATAR_DEFAULTS = dict(learner=dict(name="dqn", architecture="shared", hidden=(128,), batch_size=32, use_pevfa=False),
                        interaction=dict(inject_every=10), warmup_frames=5_000, learning_starts=5_000)

# Small tasks for quick runs on a CPU: narrower networks and shorter warm-up, same mechanisms.
SMALL_TASKS = {
    "pendulum": dict(learner=dict(hidden=(64, 64), critic_hidden=(64, 64)), surrogate=dict(horizon=50),
                     warmup_frames=2_000, learning_starts=1_000, num_test_episodes=4, buffer_size=100_000,
                     frames=30_000),
    "point": dict(learner=dict(hidden=(32, 32), critic_hidden=(32, 32)), surrogate=dict(horizon=10),
                  warmup_frames=500, learning_starts=250, num_test_episodes=4, buffer_size=50_000, frames=10_000),
}


# Plain RL: no population, so no surrogate, no injection and no soft update.
NO_POPULATION = dict(ea=dict(name="none", pop_size=0), surrogate=dict(source="none"),
                     interaction=dict(soft_update=False, inject_every=0))


def _td3(env):
    return dict(NO_POPULATION, learner=dict(name="td3", architecture="private", use_pevfa=False)), {}


def _sac(env):
    return dict(NO_POPULATION, learner=dict(name="sac", architecture="private", use_pevfa=False)), {}


def _dqn(env):
    return dict(NO_POPULATION, learner=dict(name="dqn", architecture="shared", use_pevfa=False)), {}


def _not_td3(env):
    """Tasks whose RL part is SAC (mazes, Meta-World) or DQN (MinAtar): the RL actor is injected every 10
    generations (the release's setting for its non-standard tasks)."""
    return env in MAZE_TASKS or env in MANIPULATION_TASKS or env in MINATAR_TASKS


def _evorainbow(env):
    theta, damp, tau = EVORAINBOW_TASKS.get(env, DEFAULT_EVORAINBOW)
    other = _not_td3(env)
    # The shared architecture "follows the implementation of ERL-Re2" (the paper's Appendix E): the PeVFA trains the
    # representation for the population, with TD3 and (since session 36) with SAC. DQN's heads act by argmax,
    # through which that term has no gradient, so MinAtar's EvoRainbow trains the representation by DQN's loss
    # alone (the release has no MinAtar code to say otherwise).
    return (dict(learner=dict(architecture="shared", use_pevfa=env not in MINATAR_TASKS),
                 ea=dict(name="cem", pop_size=5),
                 surrogate=dict(source="critic", form="hstep"),
                 interaction=dict(soft_update=True, **({} if other else {"inject_every": 1}))),
            {"theta": theta, "cem.damp_init": damp, "tau_ea": tau})


def _evorainbow_exp(env):
    damp, tau, *gamma = EVORAINBOW_EXP_TASKS.get(env, DEFAULT_EVORAINBOW_EXP)
    hp = {"theta": 1.0, "cem.damp_init": damp, "tau_ea": tau}
    if gamma:
        hp["td3.gamma"] = gamma[0]
    return (dict(learner=dict(architecture="private", use_pevfa=False), ea=dict(name="cem", pop_size=5),
                 surrogate=dict(source="none"),
                 interaction=dict(soft_update=True, **({} if _not_td3(env) else {"inject_every": 1}))),
            hp)


def _erl(env):
    # ERL (Khadka & Tumer 2018): vanilla GA (SSNE) over whole actors, the RL actor copied into the population
    # every 10 generations, shared replay, real evaluation. The original uses DDPG; jerl's ERL uses TD3, as the
    # paper's ERL-family comparisons do for locomotion.
    return dict(learner=dict(architecture="private", use_pevfa=False), ea=dict(name="ga", pop_size=10),
                surrogate=dict(source="none"), interaction=dict(soft_update=False, inject_every=10)), {}


def _cerl(env):
    # CERL (Khadka et al. 2019): a portfolio of 4 TD3 learners with gamma 0.9, 0.99, 0.997, 0.9995 sharing the
    # replay buffer, 10 exploration episodes per generation allocated among them by UCB (jerl.learners.portfolio),
    # each learner one update per frame; a vanilla GA over whole actors (pop 10) receives the best learner's actor
    # every 5 generations (CERL migrates all four); batch 256. Its code's GA numbers differ from ERL's (2 elites,
    # 30% of rows crossed, 5% of weights mutated): jerl uses its vanilla GA.
    return (dict(learner=dict(architecture="private", use_pevfa=False, batch_size=256,
                              portfolio_gammas=(0.9, 0.99, 0.997, 0.9995)),
                 ea=dict(name="ga", pop_size=10), surrogate=dict(source="none"),
                 interaction=dict(soft_update=False, inject_every=5), num_envs=10), {})


def _pderl(env):
    # PDERL (Bodnar et al. 2020): ERL's loop with PD-GA (Q-filtered distillation crossover, proximal mutation;
    # jerl.ea.pdga), pop 10 with 2 elites, mutation probability 0.9, mutation magnitude 0.05 (its default), the
    # RL actor copied into the population every generation on Hopper, Ant and Walker2d and every 10 elsewhere.
    # TD3 is the RL part (PDERL's code uses DDPG), as in jerl's ERL.
    sync = 1 if env in ("ant", "hopper", "walker2d") else 10
    return (dict(learner=dict(architecture="private", use_pevfa=False), ea=dict(name="pdga", pop_size=10),
                 surrogate=dict(source="none"), interaction=dict(soft_update=False, inject_every=sync)),
            {"ga.crossover_prob": 0.0, "ga.mutation_prob": 0.9, "ga.proximal_mag": 0.05})


def _erl_re2(env):
    # ERL-Re2 (Li et al. 2023): shared representation + linear heads, behaviour-level GA (crossover prob 0,
    # mutation prob 0.9), PeVFA H-step surrogate with P(real) = 0.5, no genetic soft update (the spec's summary).
    return (dict(learner=dict(architecture="shared", use_pevfa=True), ea=dict(name="bga", pop_size=5),
                 surrogate=dict(source="pevfa", form="hstep"), interaction=dict(soft_update=False, inject_every=1)),
            {"theta": 0.5, "ga.crossover_prob": 0.0, "ga.mutation_prob": 0.9})


def _cem_rl(env):
    # CEM-RL (Pourchot & Sigaud 2019), its es_grad.py with --use_td3 and its defaults: the EA-Master mode (no RL
    # actor; each generation the first 5 of 10 mirrored CEM samples take TD3 gradient steps from one shared
    # critic), sigma_init 1e-3, damp 1e-3 decaying to 1e-5, batch 100, gradient steps once 10,000 frames are
    # stored. Its networks are jerl's private actor and twin critic (400-300, LayerNorm). Unlike jerl's other
    # learners CEM-RL clips no gradient norm. Its reported score, the CEM mean's test return, is rl_test_return.
    return (dict(interaction=dict(mode="ea_master", n_grad=5, soft_update=False, inject_every=0),
                 learner=dict(name="td3", architecture="private", batch_size=100, use_pevfa=False),
                 ea=dict(name="cem", pop_size=10, antithetic=True), surrogate=dict(source="none"),
                 num_envs=0, warmup_frames=0, learning_starts=SMALL_TASKS.get(env, {}).get("learning_starts", 10_000)),
            {"cem.sigma_init": 1e-3, "cem.damp_init": 1e-3, "cem.damp_limit": 1e-5, "td3.max_grad_norm": 1e9})


def _pgps(env):
    # PGPS (Kim et al. 2021) as a composition of jerl's mechanisms (its code: docs/baselines-reference.md):
    # Parallel mode, CEM over whole actors (pop 6, its Ant setting; initial variance 7.5e-3), the TD3 actor injected
    # every generation, the Elite Policy Guide (the actor also imitates the generation's elite) and the critic as
    # a surrogate that chooses whom to evaluate (Individual Control: 2N CEM candidates, the N with the highest mean
    # Q1 over 32 stored states play), batch 256, actor lr 2e-3. Not reproduced: PGPS adapts the guide weight
    # (doubling or halving it toward an action distance of 0.05) and guides only while the RL actor scores below
    # the population mean (here a fixed td3.guide_weight whenever the elite is not the RL copy); its surrogate
    # scores 300 candidates and keeps the elite, two top-Q and two random ones, from 150k frames on; ELU networks
    # with weight decay, CEM elitism and an adaptive episode cap.
    return (dict(learner=dict(architecture="private", use_pevfa=False, batch_size=256), ea=dict(name="cem", pop_size=6),
                 surrogate=dict(source="critic", form="buffer", usage="individual", states=32),
                 interaction=dict(policy_guide=True, soft_update=False, inject_every=1)),
            {"cem.sigma_init": 7.5e-3, "td3.lr_actor": 2e-3})


def _supe_rl(env):
    # Supe-RL (Marchesini et al. 2021) as the paper's RL-Master mode: the RL learner is the main loop; each
    # generation a population is searched around the RL actor, which holds the first (elite) slot, and the actor
    # is soft-updated toward the best individual when that is not the actor itself (the genetic soft update,
    # tau_EA 0.3 from the paper's grid). The paper's interaction-mode study runs it with the vanilla GA, as here.
    return (dict(interaction=dict(mode="rl_master", soft_update=True, inject_every=1),
                 learner=dict(architecture="private", use_pevfa=False), ea=dict(name="ga", pop_size=10),
                 surrogate=dict(source="none")), {"tau_ea": 0.3})


PRESETS = {
    "cem-rl": _cem_rl,
    "cerl": _cerl,
    "supe-rl": _supe_rl,
    "pgps": _pgps,
    "erl": _erl,
    "erl-re2": _erl_re2,
    "pderl": _pderl,
    "td3": _td3,
    "sac": _sac,
    "dqn": _dqn,
    "evorainbow": _evorainbow,
    "evorainbow-exp": _evorainbow_exp,
}


def names() -> list[str]:
    return sorted(PRESETS)


def make(algo: str, env: str, **config_overrides) -> tuple[Config, HParams]:
    """The preset ``algo`` on task ``env``; ``config_overrides`` replace Config fields afterwards, as
    ``Config.replace`` takes them (``ea=dict(pop_size=10)`` changes the EA's size and keeps the preset's EA)."""
    if algo not in PRESETS:
        raise ValueError(f"unknown algo {algo!r}: algo must be one of {', '.join(names())}")
    fields, hp_overrides = PRESETS[algo](env)
    family = merge(MAZE_DEFAULTS, MAZE_TASKS[env]) if env in MAZE_TASKS else {}
    if env in MANIPULATION_TASKS:
        family = MANIPULATION_DEFAULTS
    if env in MINATAR_TASKS:
        family = MINATAR_DEFAULTS
    fields = merge(SMALL_TASKS.get(env, {}), family, fields, config_overrides)
    # One Config from all of it at once: the parts may disagree until the last is applied.
    config = Config(env=env, algo=algo, **fields)
    return config, replace_hparams(HParams(), hp_overrides)


def merge(*layers: dict) -> dict:
    """Later layers win; a component's dict merges field by field (a component object replaces it whole)."""
    out: dict = {}
    for layer in layers:
        for k, v in layer.items():
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                v = {**out[k], **v}
            elif isinstance(v, dict) and isinstance(out.get(k), Component):
                v = out[k].replace(**v)
            out[k] = v
    return out
