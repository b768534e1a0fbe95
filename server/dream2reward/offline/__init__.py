"""Offline applications of the model: dataset labelling (`d2r label`) and reward-trace plots
(`d2r score`). They score through `RewardModel`, the same engine the server wraps."""
