from jerl.learners.dqn.learner import DQN, DQNParams, DQNState, epsilon, updates_for_frames

__all__ = ["DQN", "DQNParams", "DQNState", "epsilon", "updates_for_frames"]
