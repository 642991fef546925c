"""What every tool in ``tools/`` shares: exit codes, error printing, ``--debug`` and ``--help`` text.

``@tool_main`` wraps a tool's ``main(argv)``: bad input (a :class:`bevstack.errors.BevstackError`,
a config error, a missing file, a component that refused its config) prints its message alone on
stderr and returns the error's exit code (2 bad config / data / checkpoint, 3 non-finite loss,
130 interrupted); any other exception is a bug and propagates with its traceback (rc 1).
``--debug`` (or ``BEVSTACK_DEBUG=1``) prints the traceback of bad input too (docs/training.md).
"""
from __future__ import annotations

import argparse
import functools
import os
import re
import sys
import traceback
from typing import Any, Callable, Optional, Sequence

from .errors import BevstackError, ConfigImportError
from .registry import BuildError

__all__ = ['tool_main', 'run', 'load_config', 'is_user_error', 'exit_code_of', 'message_of',
           'add_debug_flag', 'epilog', 'DEBUG_ENV']

DEBUG_ENV = 'BEVSTACK_DEBUG'
DEBUG_HELP = f'on bad input also print the traceback (or set {DEBUG_ENV}=1)'
def is_user_error(err: BaseException) -> bool:
    """Bad input whose message says what to do (no traceback needed), or a bug (False).

    A registry ``BuildError`` is bad input when the constructor's arguments did not fit its
    signature, or when what the constructor raised is: bad input itself, or a ``ValueError`` /
    ``KeyError`` (the types components use to refuse a config value).
    """
    if isinstance(err, BuildError):
        cause = err.__cause__
        return bool(err.bad_arguments) or cause is None or is_user_error(cause) or \
            isinstance(cause, (ValueError, KeyError))
    return isinstance(err, (BevstackError, FileNotFoundError))


def exit_code_of(err: BaseException) -> int:
    return int(getattr(err, 'exit_code', 2))


def message_of(err: BaseException) -> str:
    """``str(err)``; for an error a DataLoader worker raised, only the original message (torch puts
    the worker's traceback text into the re-raised error's message)."""
    text = str(err)
    if text.startswith('Caught ') and '\nOriginal Traceback' in text:
        found = list(re.finditer(rf'^(?:[\w.]+\.)?{type(err).__name__}: ', text, re.M))
        if found:
            return text[found[-1].end():].rstrip()
    return text


def _debug(argv: Optional[Sequence[str]]) -> bool:
    args = sys.argv[1:] if argv is None else [str(a) for a in argv]
    return '--debug' in args or os.environ.get(DEBUG_ENV, '') not in ('', '0')


def tool_main(main: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate ``main(argv=None)``: bad input -> message on stderr, its exit code returned."""
    @functools.wraps(main)
    def wrapper(argv: Optional[Sequence[str]] = None) -> Any:
        try:
            return main(argv)
        except Exception as err:
            if not is_user_error(err):
                raise
            if _debug(argv):
                traceback.print_exc()
            print(f'{getattr(err, "label", "error")}: {message_of(err)}', file=sys.stderr, flush=True)
            return exit_code_of(err)
    return wrapper


def run(main: Callable[..., Any]) -> None:
    """``if __name__ == '__main__': run(main)``: exit with main's int result (0 for anything else)."""
    result = main()
    sys.exit(result if isinstance(result, int) else 0)


def load_config(path: str, cfg_options: Sequence[str] = (), import_custom: bool = True):
    """``Config.fromfile(path)`` with the ``--cfg-options`` merged; a failed ``custom_imports``
    is bad input (:class:`ConfigImportError`), not a bug."""
    from .config import Config, parse_cfg_options
    try:
        cfg = Config.fromfile(path, import_custom=import_custom)
    except ImportError as err:
        raise ConfigImportError(str(err)) from err
    cfg.merge_from_dict(parse_cfg_options(list(cfg_options)))
    return cfg


def add_debug_flag(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument('--debug', action='store_true', help=DEBUG_HELP)
    return parser


def epilog(*examples: str) -> str:
    """The ``--help`` footer: examples, then the exit codes every tool shares."""
    lines = ['example:' if len(examples) == 1 else 'examples:']
    lines += [f'  {e}' for e in examples]
    lines += ['', 'exit codes: 0 done, 1 a bug (traceback printed), 2 bad config / data / checkpoint '
              '(message only; --debug adds the traceback)']
    return '\n'.join(lines)
