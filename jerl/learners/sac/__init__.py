from jerl.learners.sac.learner import SAC, SACParams, SACState

__all__ = ["SAC", "SACParams", "SACState"]
