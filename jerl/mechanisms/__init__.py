"""The small pieces ERL algorithms are made of: each a pure function over explicit values."""
