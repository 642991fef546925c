"""Cost of the checked image read against plain ``cv2.imread``: ``python -m bevstack.datasets.file_io_benchmark``.

Writes one textured JPEG per size (quality 92, as the synthetic world) into a temporary folder and
prints the median milliseconds per read of both over 5 rounds of 100 reads, alternating.
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time

import cv2
import numpy as np

from .file_io import read_image

SIZES = ((352, 192), (800, 450), (1600, 900))


def _time_ms(fn, reps: int, times: list) -> None:
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    times.append((time.perf_counter() - start) / reps * 1e3)


def main(rounds: int = 5, reps: int = 100) -> None:
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as folder:
        for w, h in SIZES:
            img = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (7, 7), 2)
            path = os.path.join(folder, f'{w}x{h}.jpg')
            cv2.imwrite(path, img, [cv2.IMWRITE_JPEG_QUALITY, 92])
            plain, checked = [], []
            for _ in range(rounds):
                _time_ms(lambda: cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB), reps, plain)
                _time_ms(lambda: read_image(path, 'bench', (h, w)), reps, checked)
            p, c = statistics.median(plain), statistics.median(checked)
            print(f'{w}x{h} ({os.path.getsize(path)} B): cv2.imread {p:.3f} ms, read_image {c:.3f} ms, '
                  f'ratio {c / p:.3f}')


if __name__ == '__main__':
    main()
