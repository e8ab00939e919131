"""Vectorised ray casting against a 2.5-D heightmap of columns (one constant height per cell).

Method (all rays of a batch in lockstep, numpy only): hierarchical grid traversal.
1. clip every ray to the interval where it is inside the map's height band [min, max] and its x-y bounds;
2. walk the blocks of the coarsest block-max grid the ray crosses (2-D DDA); a block can only be hit if the
   ray's lowest point in it (where it leaves it: rays go down) is not above the block's maximum height;
3. inside such a block, walk the next finer grid over the same interval, down to single cells, where the
   intersection with the cell's column is exact (its top face, or its side wall if the ray enters it low).
Rays leaving the map's x-y extent continue onto the plane ``z = outside_height`` (plain soil beyond the field).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros.errors import PointCloudFormatError

__all__ = ["HeightmapRaycaster", "RayHits"]

_MIN_DOWN = 1e-7
_STEP_EPS = np.float32(1e-5)  # [m] probe just past a block boundary to find the next block (float32 marching)


@dataclasses.dataclass
class RayHits:
    """Result of :meth:`HeightmapRaycaster.cast` for N rays."""

    t: np.ndarray  # (N,) float64 distance along the (unit) ray, inf = no hit
    iy: np.ndarray  # (N,) intp cell row of the hit, -1 if none or outside the map
    ix: np.ndarray  # (N,) intp cell column of the hit, -1 if none or outside the map

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)

    @property
    def in_map(self) -> np.ndarray:
        return self.iy >= 0


@dataclasses.dataclass
class _Rays:
    """Start (grid units horizontally, metres in z) and direction per unit t of a batch of rays."""

    gx: np.ndarray
    gy: np.ndarray
    z: np.ndarray
    dgx: np.ndarray
    dgy: np.ndarray
    dz: np.ndarray
    inv_dgx: np.ndarray = None  # type: ignore[assignment]
    inv_dgy: np.ndarray = None  # type: ignore[assignment]
    sx: np.ndarray = None  # type: ignore[assignment]  # 1 where the ray moves to +x (exits at the upper edge)
    sy: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.inv_dgx is None:
            # A ray exactly parallel to a grid axis gets a negligible slope so 1/d stays finite.
            dgx = np.where(self.dgx == 0.0, 1e-20, self.dgx).astype(np.float32)
            dgy = np.where(self.dgy == 0.0, 1e-20, self.dgy).astype(np.float32)
            self.dgx, self.dgy = dgx, dgy
            self.gx, self.gy = self.gx.astype(np.float32), self.gy.astype(np.float32)
            self.z, self.dz = self.z.astype(np.float32), self.dz.astype(np.float32)
            self.inv_dgx, self.inv_dgy = np.float32(1.0) / dgx, np.float32(1.0) / dgy
            self.sx, self.sy = (dgx > 0).astype(np.float32), (dgy > 0).astype(np.float32)

    def take(self, which: np.ndarray) -> "_Rays":
        return _Rays(*(getattr(self, f.name)[which] for f in dataclasses.fields(self)))


class HeightmapRaycaster:
    """Casts rays against ``height`` (ny, nx) whose cell (iy, ix) starts at (x0 + ix*cell, y0 + iy*cell)."""

    def __init__(self, height: np.ndarray, x0: float, y0: float, cell: float, *,
                 blocks: tuple[int, ...] = (16, 4), outside_height: float = 0.0) -> None:
        if height.ndim != 2 or height.size == 0:
            raise PointCloudFormatError(f"heightmap must be a non-empty 2-D array, got shape {height.shape}")
        if any(int(b) < 2 for b in blocks) or list(blocks) != sorted(blocks, reverse=True):
            raise PointCloudFormatError(f"blocks must be decreasing sizes >= 2, got {blocks}")
        self.height = np.ascontiguousarray(height, dtype=np.float32)
        self.flat = self.height.reshape(-1)
        self.ny, self.nx = self.height.shape
        self.x0, self.y0, self.cell = float(x0), float(y0), float(cell)
        self.outside_height = float(outside_height)
        self.zmax = float(self.height.max())
        self.zmin = float(self.height.min())
        self.last_steps = 0
        # (flat max grid, columns, rows, block size) from the coarsest grid down to the cells themselves.
        self.levels = [self._block_max(int(b)) + (int(b),) for b in blocks]
        self.levels.append((self.flat, self.nx, self.ny, 1))
        # All levels in one flat array, indexed per ray through its level's offset, width and block size.
        self._all_levels = np.concatenate([grid for grid, _, _, _ in self.levels])
        self._offset = np.cumsum([0] + [grid.size for grid, _, _, _ in self.levels[:-1]]).astype(np.intp)
        self._cnx = np.array([c for _, c, _, _ in self.levels], np.intp)
        self._cny = np.array([c for _, _, c, _ in self.levels], np.intp)
        self._blocks = np.array([b for _, _, _, b in self.levels], np.float32)
        # How many blocks of a level fit along one block of its parent (level 0 never climbs).
        self._ratio = np.array([1] + [self.levels[i - 1][3] // self.levels[i][3] for i in range(1, len(self.levels))],
                               np.float32)
        self._cnx_f = self._cnx.astype(np.float32)
        self._cny_f = self._cny.astype(np.float32)
        self._offset_f = self._offset.astype(np.float32)
        if self._all_levels.size >= 2**24:
            raise PointCloudFormatError("heightmap too large for float32 cell indexing (more than 16M cells)")

    def _block_max(self, block: int) -> tuple[np.ndarray, int, int]:
        """Max height of every ``block`` x ``block`` group of cells (flattened), with the grid's size."""
        cny, cnx = -(-self.ny // block), -(-self.nx // block)
        padded = np.full((cny * block, cnx * block), -np.inf, np.float32)
        padded[: self.ny, : self.nx] = self.height
        coarse = padded.reshape(cny, block, cnx, block).max(axis=(1, 3))
        return np.ascontiguousarray(coarse.reshape(-1)), cnx, cny

    def _entry_exit(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_in, t_out, t_xy_out): the band-and-bounds interval and where the ray leaves the map's x-y extent."""
        dz = d[:, 2]
        down = dz < -_MIN_DOWN
        safe_dz = np.where(down, dz, -1.0)
        t_in = np.maximum((o[:, 2] - self.zmax) / -safe_dz, 0.0)
        t_out = np.where(down, (o[:, 2] - self.zmin) / -safe_dz, -np.inf)
        t_xy_in = np.zeros(len(o))
        t_xy_out = np.full(len(o), np.inf)
        for axis, lo, hi in ((0, self.x0, self.x0 + self.nx * self.cell), (1, self.y0, self.y0 + self.ny * self.cell)):
            comp = d[:, axis]
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = (lo - o[:, axis]) / comp
                tb = (hi - o[:, axis]) / comp
            parallel = np.abs(comp) < 1e-12
            inside = (o[:, axis] >= lo) & (o[:, axis] < hi)
            t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
            t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
            t_xy_in = np.maximum(t_xy_in, t_near)
            t_xy_out = np.minimum(t_xy_out, t_far)
        return np.maximum(t_in, t_xy_in), np.minimum(t_out, t_xy_out), t_xy_out

    def cast(self, origins: np.ndarray, directions: np.ndarray, *, max_range: float = np.inf) -> RayHits:
        """First intersection of each ray ``origins + t * directions`` (unit directions) with the surface."""
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        if o.shape != d.shape:
            raise PointCloudFormatError(f"{o.shape[0]} origins for {d.shape[0]} directions")
        n = len(o)
        t_hit = np.full(n, np.inf)
        iy_hit = np.full(n, -1, np.intp)
        ix_hit = np.full(n, -1, np.intp)
        finite = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1)
        o = np.where(finite[:, None], o, 0.0)
        d = np.where(finite[:, None], d, 0.0)
        t_in, t_out, t_xy_out = self._entry_exit(o, d)
        t_out = np.minimum(t_out, max_range)
        active = np.flatnonzero(finite & (t_in < t_out))
        rays = _Rays(
            gx=(o[active, 0] - self.x0) / self.cell, gy=(o[active, 1] - self.y0) / self.cell, z=o[active, 2],
            dgx=d[active, 0] / self.cell, dgy=d[active, 1] / self.cell, dz=d[active, 2],
        )
        t, iy, ix = self._march(rays, t_in[active], t_out[active])
        t_hit[active], iy_hit[active], ix_hit[active] = t, iy, ix
        # Rays that leave the map's x-y extent without a hit land on the plane beyond the field.
        leave = finite & ~np.isfinite(t_hit) & np.isfinite(t_xy_out) & (d[:, 2] < -_MIN_DOWN)
        if leave.any():
            t_plane = (o[leave, 2] - self.outside_height) / -d[leave, 2]
            t_plane = np.maximum(t_plane, t_xy_out[leave])
            t_hit[leave] = np.where(t_plane <= max_range, t_plane, np.inf)
        return RayHits(t=t_hit, iy=iy_hit, ix=ix_hit)

    def _march(self, rays: _Rays, t_start: np.ndarray, t_end: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray within [t_start, t_end]: (t or inf, iy, ix or -1).

        One lockstep loop; every ray keeps its own level in the grid hierarchy: it descends into a block that
        may be hit, steps over a block that cannot, and climbs back up when it leaves its parent block.
        """
        n = len(t_start)
        out_t = np.full(n, np.inf)
        out_iy = np.full(n, -1, np.intp)
        out_ix = np.full(n, -1, np.intp)
        finest = len(self.levels) - 1
        pos = np.arange(n)
        level = np.zeros(n, np.intp)
        # float32 is ~2x faster here; positions stay exact to ~1 um over a 60 m field at 5 mm cells.
        t = np.asarray(t_start, dtype=np.float32).copy()
        end = np.array(t_end, dtype=np.float32)
        r = rays.take(np.arange(n))  # private copy: parked rays are marked in place
        dead = 0
        self.last_steps = 0  # ray-steps of the last cast (all levels): a load-independent cost measure
        while pos.size:
            self.last_steps += pos.size
            # Cell indices are kept as float32 (exact integers below 2**24) so no step promotes to float64.
            block = self._blocks[level]
            probe = t + _STEP_EPS
            px, py = r.gx + r.dgx * probe, r.gy + r.dgy * probe
            cx = np.clip(np.floor(px / block), 0, self._cnx_f[level] - 1)
            cy = np.clip(np.floor(py / block), 0, self._cny_f[level] - 1)
            edge_x = cx + r.sx
            edge_y = cy + r.sy
            tx = (edge_x * block - r.gx) * r.inv_dgx
            ty = (edge_y * block - r.gy) * r.inv_dgy
            t_exit = np.maximum(np.minimum(np.minimum(tx, ty), end), probe)
            index = (self._offset_f[level] + cy * self._cnx_f[level] + cx).astype(np.intp)
            top = self._all_levels[index]
            maybe = r.z + r.dz * t_exit <= top
            at_cell = level == finest
            hit = maybe & at_cell
            if hit.any():
                m = np.flatnonzero(hit)
                # Exact: the column's side wall if the ray enters it below the top, else its top face.
                z_in = r.z[m] + r.dz[m] * t[m]
                t_top = (r.z[m] - top[m]) / -r.dz[m]
                out_t[pos[m]] = np.where(z_in <= top[m], t[m], np.maximum(t_top, t[m]))
                out_iy[pos[m]], out_ix[pos[m]] = cy[m].astype(np.intp), cx[m].astype(np.intp)
            descend = maybe & ~at_cell
            empty = ~maybe
            # Step over an empty block; climb one level when the crossed edge is also the parent's edge.
            edge = np.where(tx <= ty, edge_x, edge_y)
            left_parent = np.fmod(edge, self._ratio[level]) == 0
            t = np.where(empty, t_exit, t)
            level = level + descend - (empty & left_parent & (level > 0))
            finished = hit | (empty & (t_exit >= end))
            dead += int(np.count_nonzero(finished))
            if dead > pos.size // 4:
                # Compact once a quarter of the batch is done (compacting every step costs more than it saves).
                keep = np.flatnonzero(~finished & (r.z < np.inf))
                pos, t, end, level, r = pos[keep], t[keep], end[keep], level[keep], r.take(keep)
                dead = 0
            elif finished.any():
                # Park finished rays: infinitely high, they can neither hit nor be mistaken for live rays.
                r.z[finished] = np.inf
                end[finished] = -np.inf
        return out_t, out_iy, out_ix
