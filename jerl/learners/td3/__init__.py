from jerl.learners.td3.learner import TD3, TD3Params, TD3State

__all__ = ["TD3", "TD3Params", "TD3State"]
