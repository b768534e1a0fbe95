"""Evaluation: the paper's diagnostics, ablations and baselines on labelled datasets."""
