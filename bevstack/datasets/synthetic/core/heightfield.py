"""Terrain as a gridded height map (bilinear between nodes) with per-node semantic / material ids.

Rays are intersected by marching inside the terrain's height slab.  The step is the larger of a
fine step that grows with the distance (sampling below a pixel's footprint) and a safe skip: the
ray's height above the highest node within `skip_radius` (a max-filtered copy of the grid) over its
descent rate, capped at that radius, so no crossing is jumped.  Then bisection on the first bracket
where the ray goes below the surface and a final secant step (exact on planar pieces).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class HeightField:
    """Heights (nx, ny) at nodes x0 + i * res, y0 + j * res; outside the grid the edge extends."""

    x0: float
    y0: float
    res: float
    heights: np.ndarray            # (nx, ny) float64, metres
    semantic: np.ndarray           # (nx, ny) uint8 semantic id per node
    material: np.ndarray | None = None  # (nx, ny) uint8 colour class (default: semantic)
    # (nx, ny) heights whose normals shade the surface (default: `heights`): relief added on top of
    # them is seen in depth but not in the shading (albedo that cancels the Lambert term)
    shade_heights: np.ndarray | None = None

    def __post_init__(self):
        self.heights = np.asarray(self.heights, dtype=np.float64)
        if self.heights.ndim != 2 or min(self.heights.shape) < 2:
            raise ValueError(f'HeightField heights: expected a (nx >= 2, ny >= 2) grid, got {self.heights.shape}')
        if self.semantic.shape != self.heights.shape:
            raise ValueError(f'HeightField semantic {self.semantic.shape} != heights {self.heights.shape}')
        if self.material is None:
            self.material = self.semantic
        if self.shade_heights is not None:
            self.shade_heights = np.asarray(self.shade_heights, dtype=np.float64)
            if self.shade_heights.shape != self.heights.shape:
                raise ValueError(f'HeightField shade_heights {self.shade_heights.shape} != heights {self.heights.shape}')
        self.h_min, self.h_max = float(self.heights.min()), float(self.heights.max())
        self._skip = None  # (radius m, max-filtered heights), built on first use

    def _cell(self, x, y):
        nx, ny = self.heights.shape
        gx, gy = (np.asarray(x) - self.x0) / self.res, (np.asarray(y) - self.y0) / self.res
        i = np.clip(np.floor(gx), 0, nx - 2).astype(np.int64)
        j = np.clip(np.floor(gy), 0, ny - 2).astype(np.int64)
        return i, j, np.clip(gx - i, 0.0, 1.0), np.clip(gy - j, 0.0, 1.0)

    def height(self, x, y) -> np.ndarray:
        """Bilinear height at (x, y)."""
        i, j, fx, fy = self._cell(x, y)
        h = self.heights
        return (h[i, j] * (1 - fx) * (1 - fy) + h[i + 1, j] * fx * (1 - fy)
                + h[i, j + 1] * (1 - fx) * fy + h[i + 1, j + 1] * fx * fy)

    def normal(self, x, y, heights: np.ndarray | None = None) -> np.ndarray:
        """Upward unit normals (P, 3) of the bilinear surface (of `heights`, default the field's)."""
        i, j, fx, fy = self._cell(x, y)
        h = self.heights if heights is None else heights
        hx = ((h[i + 1, j] - h[i, j]) * (1 - fy) + (h[i + 1, j + 1] - h[i, j + 1]) * fy) / self.res
        hy = ((h[i, j + 1] - h[i, j]) * (1 - fx) + (h[i + 1, j + 1] - h[i + 1, j]) * fx) / self.res
        n = np.stack([-hx, -hy, np.ones_like(hx)], -1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def shading_normal(self, x, y) -> np.ndarray:
        """Normals (P, 3) the renderer shades with: those of `shade_heights` where given."""
        return self.normal(x, y, self.shade_heights)

    def lookup(self, layer: np.ndarray, x, y) -> np.ndarray:
        """Nearest-node value of a (nx, ny) layer at (x, y)."""
        nx, ny = layer.shape
        i = np.clip(np.rint((np.asarray(x) - self.x0) / self.res), 0, nx - 1).astype(np.int64)
        j = np.clip(np.rint((np.asarray(y) - self.y0) / self.res), 0, ny - 1).astype(np.int64)
        return layer[i, j]

    def _max_near(self, radius: float):
        if self._skip is None or self._skip[0] != radius:
            from scipy.ndimage import maximum_filter
            k = 2 * int(np.ceil(radius / self.res)) + 1
            self._skip = (radius, maximum_filter(self.heights, size=k, mode='nearest'))
        return self._skip[1]

    def intersect(self, origin, dirs: np.ndarray, max_t: float = 100.0, min_step: float | None = None,
                  rel_step: float = 0.02, n_bisect: int = 12, skip_radius: float = 2.0) -> np.ndarray:
        """Ray parameter t (P,) of the first terrain hit of rays o + t d (inf: none within max_t,
        in units of d). `origin` is (3,) or (P, 3)."""
        scale = np.linalg.norm(dirs, axis=1)
        d = dirs / scale[:, None]
        o = np.broadcast_to(np.asarray(origin, dtype=np.float64), d.shape)
        lo, hi = _slab(o[:, 2], d[:, 2], self.h_min - 1e-3, self.h_max + 1e-3, max_t)
        out = np.full(len(d), np.inf)
        live = np.nonzero(lo < hi)[0]
        step0 = self.res if min_step is None else min_step
        t = lo[live]
        f = self._gap(o[live], d[live], t)
        above = f > 0
        live, t, f = live[above], t[above], f[above]  # rays starting under the terrain see nothing
        brackets = []
        top = self._max_near(skip_radius)
        safe_h = skip_radius - self.res  # the nearest node's window covers this radius around the point
        horiz = np.hypot(d[:, 0], d[:, 1])
        descent = np.maximum(-d[:, 2], 0.0)
        while len(live):
            p = o[live] + t[:, None] * d[live]
            clear = p[:, 2] - self.lookup(top, p[:, 0], p[:, 1])
            with np.errstate(divide='ignore', invalid='ignore'):
                skip = np.where(clear > 0, np.minimum(clear / descent[live], safe_h / horiz[live]), 0.0)
            step = np.maximum(np.maximum(step0, rel_step * t), np.nan_to_num(skip, posinf=max_t))
            t_new = np.minimum(t + step, hi[live])
            f_new = self._gap(o[live], d[live], t_new)
            crossed = f_new <= 0
            if crossed.any():
                brackets.append((live[crossed], t[crossed], t_new[crossed], f[crossed], f_new[crossed]))
            go = ~crossed & (t_new < hi[live])
            live, t, f = live[go], t_new[go], f_new[go]
        if brackets:
            idx, a, b, fa, fb = (np.concatenate(v) for v in zip(*brackets))
            out[idx] = self._refine(o[idx], d[idx], a, b, fa, fb, n_bisect)
        return out / scale

    def _gap(self, o, d, t):
        p = o + t[:, None] * d
        return p[:, 2] - self.height(p[:, 0], p[:, 1])

    def _refine(self, o, d, a, b, fa, fb, n_bisect):
        """Bisection on [a, b] (gap fa > 0 >= fb), then one secant step inside the last bracket."""
        for _ in range(n_bisect):
            m = 0.5 * (a + b)
            fm = self._gap(o, d, m)
            below = fm <= 0
            b, fb = np.where(below, m, b), np.where(below, fm, fb)
            a, fa = np.where(below, a, m), np.where(below, fa, fm)
        return a + (b - a) * fa / np.maximum(fa - fb, 1e-12)


def _slab(oz, dz, z_lo, z_hi, max_t):
    """Ray-parameter range (lo, hi) of unit rays inside z_lo <= z <= z_hi, clipped to [0, max_t]."""
    with np.errstate(divide='ignore', invalid='ignore'):
        t1, t2 = (z_lo - oz) / dz, (z_hi - oz) / dz
    flat = np.abs(dz) < 1e-12
    inside = (oz >= z_lo) & (oz <= z_hi)
    lo = np.where(flat, np.where(inside, 0.0, np.inf), np.minimum(t1, t2))
    hi = np.where(flat, np.where(inside, max_t, -np.inf), np.maximum(t1, t2))
    return np.maximum(lo, 0.0), np.minimum(hi, max_t)


def ramp_heights(nx: int, ny: int, res: float, slope: float, axis: int = 0, start: float = 0.0):
    """(nx, ny) heights of a plane rising `slope` (dz / dx) along grid axis `axis` from `start` m."""
    coord = np.arange(nx if axis == 0 else ny) * res - start
    ramp = np.maximum(coord, 0.0) * slope
    return np.broadcast_to(ramp[:, None] if axis == 0 else ramp[None, :], (nx, ny)).copy()
