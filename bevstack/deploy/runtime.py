"""The optional deploy dependencies (onnx, onnxruntime): imported on use, with the install line when missing."""
from __future__ import annotations

import importlib
from typing import Optional, Sequence

from ..errors import BevstackError

__all__ = ['MissingExtraError', 'require', 'ort_session', 'INSTALL_HINT']


class MissingExtraError(BevstackError, ImportError):
    """The deploy extra (onnx / onnxruntime) is not installed; the message gives the install line."""


INSTALL_HINT = "pip install -e '.[deploy]'  (installs onnx and onnxruntime; `make test` does it)"


def require(name: str):
    """``import name`` (``onnx`` or ``onnxruntime``), or an ImportError that says how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise MissingExtraError(f'bevstack.deploy needs the {name!r} package, which is not installed ({err}); '
                                f'install the deploy extra: {INSTALL_HINT}') from err


def ort_session(path: str, threads: Optional[int] = None, providers: Optional[Sequence[str]] = None):
    """An onnxruntime InferenceSession (CPU provider unless ``providers``; ``threads`` intra-op threads)."""
    ort = require('onnxruntime')
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(path, opts, providers=list(providers or ['CPUExecutionProvider']))
