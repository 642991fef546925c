"""The base of bevstack's own error types: bad input a user can fix, with a message that says how.

A tool (``bevstack.cli.run_main``) prints such an error's message alone and exits with its
``exit_code`` (2: bad config / data / checkpoint); any other exception is a bug and keeps its
traceback (rc 1).  Subclass :class:`BevstackError` for a new error of this kind (alongside the
builtin type callers already catch, e.g. ``class DataError(BevstackError, RuntimeError)``).
"""
from __future__ import annotations

__all__ = ['BevstackError', 'ConfigKeyError', 'UnknownTypeError', 'ConfigImportError', 'ConfigValueError', 'UsageError']


class BevstackError(Exception):
    """Bad config, data or checkpoint; ``str(err)`` names the file / key / value and what to do."""

    exit_code = 2
    label = 'error'  # the word the tools print before the message


class ConfigKeyError(BevstackError, KeyError):
    """A config key that is missing or names nothing; the message lists what exists."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ''


class UnknownTypeError(ConfigKeyError):
    """A ``type=`` name no registry of the family holds; the message lists close names."""


class ConfigImportError(BevstackError, ImportError):
    """A module a config's ``custom_imports`` names could not be imported."""


class ConfigValueError(BevstackError, ValueError):
    """A config value a component refuses (e.g. an option not allowed in test mode)."""


class UsageError(BevstackError, ValueError):
    """Command-line options a tool refuses (a missing companion option, nothing to do)."""

