"""The one place the datasets read sample files: images, 16-bit / label PNGs and LiDAR points.

Every reader checks that the file is whole before decoding, because a decoder that meets a cut
file may fill the rest silently (cv2/libjpeg only print ``Premature end of JPEG file``):
a JPEG must end with its end-of-image marker, a PNG with its ``IEND`` chunk, a point file must
hold whole points.  A bad file raises :class:`SampleLoadError` naming the file and the sample
token, which ``NuScenesDataset(skip_bad_samples=True)`` skips in training (docs/datasets.md).
"""
from __future__ import annotations

import json
import os
from typing import Iterable, Optional

import cv2
import numpy as np

from .errors import DataError, SampleLoadError

__all__ = ['corrupt_json_error', 'read_bytes', 'check_complete', 'decode_image', 'read_image', 'read_png', 'read_png16',
           'read_points']

JPEG_SOI, JPEG_EOI = b'\xff\xd8', b'\xff\xd9'
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
PNG_IEND = b'\x00\x00\x00\x00IEND\xaeB`\x82'  # length 0, type, CRC of a PNG's last chunk
REDO = 're-download or regenerate it (python tools/create_data.py synthetic --out DIR for the synthetic world)'


def corrupt_json_error(paths: Iterable[str], how_to_fix: str) -> Optional[DataError]:
    """A :class:`DataError` naming the first of ``paths`` that is not valid JSON (a cut or edited
    table), or None when all parse.  Called after a loader (the devkit) failed, so whole tables
    are parsed only on that path."""
    for path in paths:
        try:
            with open(path, 'rb') as f:
                json.loads(f.read())
        except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
            size = os.path.getsize(path)
            return DataError(f'{path} is not valid JSON ({size} bytes; {err}): the file is cut or '
                             f'corrupt; {how_to_fix}')
        except OSError:
            continue
    return None


def _error(path: str, token: str, what: str) -> SampleLoadError:
    return SampleLoadError(f'file {path} of sample {token} {what}', token, path)


def read_bytes(path: str, token: str, kind: str = 'file') -> bytes:
    """The file's bytes; a missing file names the file and the sample token."""
    try:
        with open(path, 'rb') as f:
            return f.read()
    except FileNotFoundError:
        raise SampleLoadError(f'{kind} file {path} of sample {token} does not exist; check the '
                              f'dataroot or rebuild the data', token, path) from None
    except OSError as err:
        raise _error(path, token, f'cannot be read ({err})') from err


def check_complete(data: bytes, path: str, token: str) -> None:
    """Refuse a JPEG without its end-of-image marker or a PNG without its IEND chunk (cut files).

    Trailing zero padding after the JPEG marker is allowed (some cameras write it).
    """
    if data[:2] == JPEG_SOI:
        if data.rstrip(b'\x00')[-2:] != JPEG_EOI:
            raise _error(path, token, f'is a truncated JPEG ({len(data)} bytes, no end-of-image '
                                      f'marker FFD9); {REDO}')
    elif data[:8] == PNG_SIGNATURE:
        if data[-12:] != PNG_IEND:
            raise _error(path, token, f'is a truncated PNG ({len(data)} bytes, no IEND chunk at '
                                      f'the end); {REDO}')


def decode_image(data: bytes, path: str, token: str, flags: int) -> np.ndarray:
    """cv2-decode checked bytes; undecodable data names the file and the token."""
    check_complete(data, path, token)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise _error(path, token, f'is corrupt or not an image cv2 can decode; {REDO}')
    return img


def read_image(path: str, token: str, expected_hw=None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a camera image; a missing, cut, corrupt or wrongly sized file raises
    :class:`SampleLoadError` naming the file and the sample token."""
    img = decode_image(read_bytes(path, token, 'image'), path, token, cv2.IMREAD_COLOR)
    if expected_hw is not None and tuple(img.shape[:2]) != tuple(expected_hw):
        raise _error(path, token, f'is {img.shape[1]}x{img.shape[0]} but the info cache says '
                                  f'{expected_hw[1]}x{expected_hw[0]}; the file was replaced or '
                                  f'the cache is stale')
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_png(path: str, token: str, dtype=np.uint8) -> np.ndarray:
    """A single-channel PNG as stored (label / semantic maps: uint8; depth: uint16), checked."""
    data = read_bytes(path, token, 'PNG')
    if data[:8] != PNG_SIGNATURE:
        raise _error(path, token, f'is not a PNG (no PNG signature); {REDO}')
    img = decode_image(data, path, token, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype != np.dtype(dtype):
        raise _error(path, token, f'holds a {img.dtype} image of shape {img.shape}, expected a '
                                  f'single-channel {np.dtype(dtype)} PNG')
    return img


def read_png16(path: str, token: str) -> np.ndarray:
    """(H, W) uint16 of a 16-bit PNG (e.g. depth in millimetres), checked like :func:`read_png`."""
    return read_png(path, token, np.uint16)


def read_points(path: str, token: str, stride: int = 5, dtype=np.float32) -> np.ndarray:
    """(N, stride) points of a raw point file (nuScenes ``.pcd.bin``: x, y, z, intensity, ring);
    a size that is not a whole number of points names the file, the size and the stride."""
    if not os.path.isfile(path):
        raise SampleLoadError(f'LiDAR file {path} of sample {token} does not exist; check the '
                              f'dataroot or rebuild the data', token, path)
    point_bytes = stride * np.dtype(dtype).itemsize
    size = os.path.getsize(path)
    if size % point_bytes:
        raise _error(path, token, f'is {size} bytes, not a multiple of the point stride {point_bytes} '
                                  f'bytes ({stride} x {np.dtype(dtype)}); the file is cut or corrupt, '
                                  f'{REDO}')
    return np.fromfile(path, dtype=dtype).reshape(-1, stride)
