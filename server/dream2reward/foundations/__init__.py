"""Foundations every other package builds on: typed errors and batch invariance.

Nothing here knows about the model, encoders, serving or files on disk.
"""
