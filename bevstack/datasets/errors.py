"""Exceptions of the dataset pipeline: each names the file, key or value and what to do."""
from bevstack.errors import BevstackError


class DataError(BevstackError, RuntimeError):
    """Bad input data (tables, cache, config values); the message says what to do."""


class SampleLoadError(DataError):
    """One sample could not be loaded (e.g. a missing or corrupt image); names file and token.

    ``NuScenesDataset(skip_bad_samples=True)`` counts and skips these; anything else propagates.
    """

    def __init__(self, message: str, sample_token: str = '', path: str = ''):
        super().__init__(message)
        self.sample_token = sample_token
        self.path = path
