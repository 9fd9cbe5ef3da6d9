"""Domain errors. The CLI turns each into one line and exit code 2."""

from __future__ import annotations


class DatafactoryError(Exception):
    """Base class of every error that is the user's to fix."""


class ManifestError(DatafactoryError):
    """A run manifest is malformed: names the file, the key, the value, what is accepted.

    ``problems`` holds each problem as a line of its own (``datafactory validate`` prints
    them so); the message is all of them on one line.
    """

    def __init__(self, message: str, problems: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.problems = problems or (message,)


class SceneError(DatafactoryError):
    """A scene cannot be built, loaded or sampled."""


class ShardError(DatafactoryError):
    """A shard is missing, partial, corrupt or was made from another manifest."""


class RunLockedError(DatafactoryError):
    """Another run holds the lock on this output directory."""


class OutDirError(DatafactoryError):
    """An output directory datafactory must not write into (or delete from)."""


class ModelFileError(ShardError):
    """A model file (``model.pt``, ``*.safetensors``) that is missing, truncated, foreign or
    does not fit the net it is read into: names the file and what is wrong with it."""
