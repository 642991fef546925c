"""The optional deploy dependencies (onnx, onnxruntime): imported on use, with the install line when missing."""
from __future__ import annotations

import importlib

__all__ = ['require', 'INSTALL_HINT']

INSTALL_HINT = "pip install -e '.[deploy]'  (installs onnx and onnxruntime; `make test` does it)"


def require(name: str):
    """``import name`` (``onnx`` or ``onnxruntime``), or an ImportError that says how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise ImportError(f'bevstack.deploy needs the {name!r} package, which is not installed ({err}); '
                          f'install the deploy extra: {INSTALL_HINT}') from err
