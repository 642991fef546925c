"""The error and warning types of config loading, and the closest-names hint they share."""
from __future__ import annotations

import difflib
from typing import Iterable

from ..errors import BevstackError

__all__ = ['ConfigError', 'ConfigWarning', 'closest_hint']


class ConfigError(BevstackError, ValueError):
    """A config file, reference or override is wrong; the message names the file or key."""


class ConfigWarning(UserWarning):
    """A config file sets a key that none of its bases defines (often a typo)."""


def closest_hint(name: object, names: Iterable[object]) -> str:
    """``"closest: 'a', 'b'"`` for the names most like ``name``, else the names there are."""
    names = [str(n) for n in names]
    close = difflib.get_close_matches(str(name), names, n=3, cutoff=0.6)
    if close:
        return 'closest: ' + ', '.join(repr(c) for c in close)
    return f'keys there: {sorted(names)}' if names else 'there are no keys there'
