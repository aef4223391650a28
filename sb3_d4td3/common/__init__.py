"""Pieces shared by the algorithms: the n-step prioritized replay buffer and its segment trees."""
