"""Checkpoints of tensors and plain Python data only, written atomically (temp file + rename).

``torch.load(path, weights_only=True)`` loads every file written here: RNG states are stored as
tensors and lists, the config as text.
"""
from __future__ import annotations

import os
import random
from typing import Any, Dict, List, Optional

import numpy as np
import torch
from torch import nn

from ..errors import BevstackError

__all__ = ['CheckpointError', 'save_checkpoint', 'remove_stale_temp_files', 'load_checkpoint', 'load_model_weights',
           'compare_state_dicts', 'get_rng_state', 'set_rng_state', 'unwrap_model']


class CheckpointError(BevstackError, RuntimeError):
    """A checkpoint is missing, unreadable or does not fit the model; the message says which."""


def unwrap_model(model: nn.Module) -> nn.Module:
    """The bare module inside DistributedDataParallel / DataParallel."""
    return model.module if hasattr(model, 'module') and isinstance(model, nn.Module) else model


def save_checkpoint(state: Dict[str, Any], path: str) -> None:
    """Write ``state`` to ``path`` atomically: a failed or killed write leaves the old file intact."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f'{path}.tmp.{os.getpid()}'
    try:
        with open(tmp, 'wb') as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temp_files(work_dir: str) -> List[str]:
    """Delete the ``*.tmp.<pid>`` files :func:`save_checkpoint` left in ``work_dir`` (and below)
    when killed mid-write; only those whose pid no longer runs, so a live writer (another run
    in the same folder) keeps its file.  Returns the removed paths."""
    removed = []
    for folder, _, files in os.walk(work_dir):
        for name in files:
            stem, sep, pid = name.rpartition('.tmp.')
            if not sep or not stem or not pid.isdigit() or _pid_alive(int(pid)):
                continue
            path = os.path.join(folder, name)
            try:
                os.remove(path)
            except FileNotFoundError:
                continue
            removed.append(path)
    return removed


def load_checkpoint(path: str, map_location: str | torch.device = 'cpu') -> Dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; errors name the file and what to do."""
    if not os.path.isfile(path):
        raise CheckpointError(f'checkpoint not found: {path}')
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated file, pickle of arbitrary objects, wrong format
        raise CheckpointError(f'cannot read checkpoint {path}: {type(err).__name__}: {err}. '
                              f'bevstack checkpoints hold tensors and plain data only; a file '
                              f'from another tool may need converting') from err
    if not isinstance(ckpt, dict):
        raise CheckpointError(f'checkpoint {path} holds a {type(ckpt).__name__}, expected a dict')
    return ckpt


def compare_state_dicts(model_sd: Dict[str, torch.Tensor], ckpt_sd: Dict[str, torch.Tensor]):
    """(missing, unexpected, mismatched) keys; mismatched items are ``'key: ckpt (..) vs model (..)'``."""
    missing = sorted(k for k in model_sd if k not in ckpt_sd)
    unexpected = sorted(k for k in ckpt_sd if k not in model_sd)
    mismatched = sorted(f'{k}: checkpoint {tuple(ckpt_sd[k].shape)} vs model '
                        f'{tuple(model_sd[k].shape)}'
                        for k in model_sd if k in ckpt_sd and ckpt_sd[k].shape != model_sd[k].shape)
    return missing, unexpected, mismatched


def _key_report(title: str, keys: List[str], limit: int = 20) -> str:
    if not keys:
        return ''
    shown = '\n    '.join(keys[:limit])
    more = f'\n    ... and {len(keys) - limit} more' if len(keys) > limit else ''
    return f'\n  {title} ({len(keys)}):\n    {shown}{more}'


def load_model_weights(model: nn.Module, ckpt: Dict[str, Any], strict: bool = True,
                       source: str = '<checkpoint>') -> Dict[str, List[str]]:
    """Load ``ckpt['state_dict']`` (or a bare state dict) into ``model``.

    ``strict=True`` raises :class:`CheckpointError` listing missing, unexpected and
    shape-mismatched keys; ``strict=False`` loads what fits and returns the lists.
    """
    state = ckpt.get('state_dict', ckpt)
    state = {k[len('module.'):] if k.startswith('module.') else k: v for k, v in state.items()}
    model = unwrap_model(model)
    missing, unexpected, mismatched = compare_state_dicts(model.state_dict(), state)
    if strict and (missing or unexpected or mismatched):
        raise CheckpointError(
            f'checkpoint {source} does not fit the model (was it trained with another config?)'
            + _key_report('missing keys (in the model, not in the checkpoint)', missing)
            + _key_report('unexpected keys (in the checkpoint, not in the model)', unexpected)
            + _key_report('shape mismatches', mismatched))
    bad = {m.split(':')[0] for m in mismatched}
    model.load_state_dict({k: v for k, v in state.items() if k not in bad}, strict=False)
    return dict(missing=missing, unexpected=unexpected, mismatched=mismatched)


# ------------------------------------------------------------------------ RNG states as data
def get_rng_state() -> Dict[str, Any]:
    """torch / numpy / python RNG states as tensors and lists (``weights_only``-loadable)."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = dict(
        torch=torch.get_rng_state(),
        numpy=dict(kind=np_state[0], key=torch.from_numpy(np_state[1].astype(np.int64)),
                   pos=int(np_state[2]), has_gauss=int(np_state[3]), cached=float(np_state[4])),
        python=[py_state[0], list(py_state[1]), py_state[2]],
    )
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state['cuda'] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict[str, Any]) -> None:
    """Inverse of :func:`get_rng_state`."""
    torch.set_rng_state(state['torch'])
    nps = state['numpy']
    np.random.set_state((nps['kind'], nps['key'].numpy().astype(np.uint32), nps['pos'],
                         nps['has_gauss'], nps['cached']))
    py = state['python']
    random.setstate((py[0], tuple(py[1]), py[2]))
    if 'cuda' in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state['cuda'])


def checkpoint_meta(ckpt: Dict[str, Any]) -> Optional[Dict[str, Any]]:
    """The ``meta`` block (epoch, iteration, config text) of a training checkpoint."""
    return ckpt.get('meta')
