"""JSON reading for the evaluators: orjson parsing with the cyclic GC paused.

Submissions and the nuScenes tables are millions of small acyclic objects: orjson parses them
faster than the stdlib, and pausing the GC keeps collections from traversing all of them.
Files are parsed from a private memory map (no copy of the bytes; pages written only where a
literal is overwritten).  orjson refuses the ``NaN``/``Infinity`` literals that the stdlib
writes (a NaN velocity in a submission): :func:`load_json_fast` reads each ``NaN`` as the
string :data:`NAN_MARK` (overwritten in place, same length), which a reader maps back to NaN
where a number belongs; :func:`load_json` falls back to the stdlib, which reads them exactly.
"""
from __future__ import annotations

import contextlib
import gc
import json
import mmap
import os
from typing import Any, Optional, Tuple

import orjson

JSONDecodeError = json.JSONDecodeError  # orjson.JSONDecodeError is a subclass
NAN_MARK = 'N'  # what load_json_fast reads a NaN literal as (hashable: a reader maps it by dict)
_MARK_LITERAL = b'"N"'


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


@contextlib.contextmanager
def _mapped(path: str):
    """The file's bytes as a writable private map (copy-on-write; a bytearray if empty)."""
    with open(path, 'rb') as f:
        if not os.fstat(f.fileno()).st_size:
            yield bytearray(f.read())
            return
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY)
    try:
        yield buf
    finally:
        buf.close()


def _orjson(buf) -> Any:
    with memoryview(buf) as view:
        return orjson.loads(view)


def load_json(path: str, fast: bool = True) -> Any:
    """Parse the JSON file at ``path`` (GC paused): orjson, the stdlib if orjson refuses it."""
    with gc_paused(), _mapped(path) as buf:
        if fast:
            try:
                return _orjson(buf)
            except orjson.JSONDecodeError:
                pass
        return json.loads(buf[:])


def overwrite_nan_literals(buf) -> Optional[int]:
    """Overwrite each ``NaN`` literal in place with ``"N"`` (same length, no copy) -> count;
    None (stopped) where the bytes already hold that string.  One memchr scan for ``N``."""
    count, i = 0, buf.find(b'N')
    while i >= 0:
        if buf[i:i + 3] == b'NaN':
            buf[i:i + 3] = _MARK_LITERAL
            count += 1
            i += 3
        elif buf[i - 1:i + 2] == _MARK_LITERAL:
            return None
        else:
            i += 1
        i = buf.find(b'N', i)
    return count


def load_json_fast(path: str) -> Tuple[Any, bool]:
    """-> (parsed, exact).  Where only ``NaN`` literals stop orjson, each is read as the string
    NAN_MARK (exact = False: a reader maps it to NaN where a number belongs; never so when the
    file holds that string itself); otherwise as :func:`load_json`."""
    with gc_paused():
        with _mapped(path) as buf:
            if buf.find(b'NaN') < 0:
                try:
                    return _orjson(buf), True
                except orjson.JSONDecodeError:
                    return json.loads(buf[:]), True
            if overwrite_nan_literals(buf):
                try:
                    return _orjson(buf), False
                except orjson.JSONDecodeError:
                    pass
        return load_json(path, fast=False), True
