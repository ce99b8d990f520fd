"""Gradient learners (the "RL" half of ERL). Each is init / train over explicit state."""
