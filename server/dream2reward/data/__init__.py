"""Datasets: the on-disk format, episode files, readers and the Meta-World generator."""

from dream2reward.data.dataset import Dataset, DatasetWriter, EpisodeRecord
from dream2reward.data.episode import Episode, uniform_timestamps

__all__ = ["Dataset", "DatasetWriter", "Episode", "EpisodeRecord", "uniform_timestamps"]
