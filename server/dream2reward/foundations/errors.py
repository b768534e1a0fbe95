"""Typed errors a user can act on.

Every message says what was wrong and what to do instead. The serving layer maps these
onto gRPC status codes; the CLI prints them without a traceback.
"""

from __future__ import annotations


class D2RError(Exception):
    """Base class of every error Dream2Reward raises on purpose."""


class DataError(D2RError):
    """A dataset, episode or video file is missing, unreadable or malformed."""

    def __init__(self, path: object, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):  # picklable, so it crosses process boundaries (Ray actors) intact
        return type(self), (self.path, self.problem)


class InputError(D2RError, ValueError):
    """Frames, timestamps or task text passed to a model call are unusable."""


class CheckpointError(D2RError):
    """A checkpoint is missing, corrupt, or was written by an incompatible version."""


class EncoderMismatchError(CheckpointError):
    """A checkpoint is being loaded with encoders other than the ones it was trained with."""


class MissingExtraError(D2RError):
    """A feature needs an optional extra (`pip install 'dream2reward[EXTRA]'`) not installed."""

    @classmethod
    def needs(cls, what: str, extra: str) -> MissingExtraError:
        """`what` (what needs which package) and the install commands of `extra`."""
        return cls(
            f"{what}; install the extra: pip install 'dream2reward[{extra}]' "
            f"(from a checkout: pip install -c constraints.txt -e '.[{extra}]')"
        )


class ClusterError(D2RError):
    """A cluster to run on cannot be reached or started: the Ray cluster of `d2r label --ray`,
    a replica or the proxy of `d2r cluster up`."""
