"""JSON reading for the evaluators: orjson parsing with the cyclic GC paused.

Submissions and the nuScenes tables are millions of small acyclic objects: orjson parses them
faster than the stdlib, and pausing the GC keeps collections from traversing all of them.
orjson refuses the ``NaN``/``Infinity`` literals that the stdlib writes (a NaN velocity in a
submission): :func:`load_json_fast` reads each as ``[]`` (in place, same length), which a reader maps back to
NaN where a number belongs; :func:`load_json` falls back to the stdlib, which reads them exactly.
"""
from __future__ import annotations

import contextlib
import gc
import json
import os
from typing import Any, Tuple

import orjson

JSONDecodeError = json.JSONDecodeError  # orjson.JSONDecodeError is a subclass


@contextlib.contextmanager
def gc_paused():
    """Pause the cyclic garbage collector for the block (restored even on error)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _read(path: str) -> bytearray:
    with open(path, 'rb') as f:
        buf = bytearray(os.fstat(f.fileno()).st_size)
        n = f.readinto(buf)
    del buf[n:]
    return buf


def load_json(path: str, fast: bool = True) -> Any:
    """Parse the JSON file at ``path`` (GC paused): orjson, the stdlib if orjson refuses it."""
    data = _read(path)
    with gc_paused():
        if fast:
            try:
                return orjson.loads(data)
            except orjson.JSONDecodeError:
                pass
        return json.loads(data)


def overwrite_nan_literals(buf: bytearray) -> int:
    """Overwrite each ``NaN`` literal in place with ``[] `` (same length, no copy) -> count."""
    count, i = 0, buf.find(b'NaN')
    while i >= 0:
        buf[i:i + 3] = b'[] '
        count += 1
        i = buf.find(b'NaN', i + 3)
    return count


def load_json_fast(path: str) -> Tuple[Any, bool]:
    """-> (parsed, exact).  Where only ``NaN`` literals stop orjson, each is read as an empty
    list (exact = False: a reader maps ``[]`` in a number's place to NaN); otherwise as
    :func:`load_json`."""
    data = _read(path)
    with gc_paused():
        if b'NaN' in data and b'Infinity' not in data:
            overwrite_nan_literals(data)
            try:
                return orjson.loads(data), False
            except orjson.JSONDecodeError:
                data = _read(path)
        try:
            return orjson.loads(data), True
        except orjson.JSONDecodeError:
            return json.loads(data), True
