"""The fixed RGB-D camera and the orthographic projection into heightmaps.

The camera looks straight down from ``camera_height_m`` above the workspace centre with
VPG's pinhole intrinsics. Depth is back-projected to a point cloud and, per 2 mm cell,
the highest point wins (orthographic projection along gravity, as VPG). The index of the
winning camera pixel of each cell is kept (:class:`Projection`), so colour, the simulator
segmentation buffer and any camera-space mask project with one gather.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sag.sections.env import WORKSPACE, EnvConfig

TABLE_Z = 0.0  #: world height of the table top
FLAT_Z = 0.002  #: points lower than this are table: no need to sort them


@dataclass
class Frame:
    """One rendering at camera resolution.

    Attributes:
        rgb: ``(H, W, 3)`` uint8.
        depth: ``(H, W)`` float32 metric depth along the optical axis (m).
        seg: ``(H, W)`` int32 simulator body id per pixel, -1 background.
    """

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray


@dataclass
class Projection:
    """The orthographic projection of one frame.

    Attributes:
        winner: ``(S*S,)`` int64 flat camera-pixel index of each cell's highest point,
            -1 where no point fell in the cell.
        height: ``(S, S)`` float32 height above the table (0 where empty).
    """

    winner: np.ndarray
    height: np.ndarray

    def gather(self, image: np.ndarray, fill: int | float = 0) -> np.ndarray:
        """Project a camera-space image ``(H, W, ...)`` into the heightmap."""
        s = self.height.shape[0]
        flat = image.reshape(-1, *image.shape[2:])
        out = np.full((s * s, *image.shape[2:]), fill, dtype=image.dtype)
        ok = self.winner >= 0
        out[ok] = flat[self.winner[ok]]
        return out.reshape(s, s, *image.shape[2:])


class Camera:
    """A pinhole camera above the table; renders with the TINY renderer."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        (x0, x1), (y0, y1), _ = WORKSPACE
        self.eye = np.array([(x0 + x1) / 2, (y0 + y1) / 2, TABLE_Z + cfg.camera_height_m])
        target = self.eye - np.array([0.0, 0.0, 1.0])
        # image "up" is world +x: image rows run along -x, columns along +y
        self.view = p.computeViewMatrix(self.eye.tolist(), target.tolist(), [1.0, 0.0, 0.0])
        self.proj = self._projection_matrix()
        view = np.array(self.view, dtype=np.float64).reshape(4, 4).T  # world -> GL camera
        self.cam_pose = np.linalg.inv(view) @ np.diag([1.0, -1.0, -1.0, 1.0])
        self.intrinsics = np.array([[cfg.fx, 0, cfg.cx], [0, cfg.fy, cfg.cy], [0, 0, 1]], dtype=np.float32)
        u, v = np.meshgrid(np.arange(cfg.camera_width), np.arange(cfg.camera_height))
        rays_cam = np.stack(
            [(u + 0.5 - cfg.cx) / cfg.fx, (v + 0.5 - cfg.cy) / cfg.fy, np.ones_like(u, dtype=np.float64)], -1
        ).reshape(-1, 3)
        rays = (rays_cam @ self.cam_pose[:3, :3].T).astype(np.float32)
        self._rx, self._ry, self._rz = (np.ascontiguousarray(rays[:, i]) for i in range(3))
        self._origin = self.cam_pose[:3, 3].astype(np.float32)

    def _projection_matrix(self) -> list[float]:
        """OpenGL projection (column-major list) reproducing the pinhole intrinsics."""
        c = self.cfg
        w, h, n, f = c.camera_width, c.camera_height, c.near, c.far
        m = np.array(
            [
                [2 * c.fx / w, 0, 1 - 2 * c.cx / w, 0],
                [0, 2 * c.fy / h, 2 * c.cy / h - 1, 0],
                [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                [0, 0, -1, 0],
            ]
        )
        return m.T.reshape(-1).tolist()

    def render(self, client) -> Frame:
        """Render RGB, metric depth and the segmentation buffer."""
        c = self.cfg
        _, _, rgba, zbuf, seg = client.getCameraImage(
            c.camera_width, c.camera_height, self.view, self.proj, renderer=p.ER_TINY_RENDERER
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(c.camera_height, c.camera_width, 4)
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(c.camera_height, c.camera_width)
        depth = c.far * c.near / (c.far - (c.far - c.near) * zbuf)
        seg = np.asarray(seg, dtype=np.int32).reshape(c.camera_height, c.camera_width)
        return Frame(rgba[..., :3].copy(), depth.astype(np.float32), seg)

    def world_to_pixel(self, xyz: np.ndarray) -> np.ndarray:
        """Project world points ``(..., 3)`` to camera pixels ``(..., 2)`` (u, v)."""
        pts = np.asarray(xyz, dtype=np.float64)
        inv = np.linalg.inv(self.cam_pose)
        cam = pts @ inv[:3, :3].T + inv[:3, 3]
        u = self.cfg.fx * cam[..., 0] / cam[..., 2] + self.cfg.cx
        v = self.cfg.fy * cam[..., 1] / cam[..., 2] + self.cfg.cy
        return np.stack([u, v], -1)

    def project(self, depth: np.ndarray) -> Projection:
        """Orthographic projection of a depth image: highest point per heightmap cell."""
        res = self.cfg.heightmap_resolution
        s = self.cfg.heightmap_size
        (x0, _), (y0, _), (z0, z1) = WORKSPACE
        d = depth.reshape(-1)
        fc = (self._origin[0] - x0 + d * self._rx) / res  # column, continuous
        fr = (self._origin[1] - y0 + d * self._ry) / res  # row, continuous
        z = self._origin[2] - TABLE_Z + d * self._rz
        ok = (fc >= 0) & (fc < s) & (fr >= 0) & (fr < s) & (z >= z0) & (z <= z1)
        col = fc.astype(np.int64)
        row = fr.astype(np.int64)
        pix = np.flatnonzero(ok)
        cell = row[ok] * s + col[ok]
        zz = z[ok]
        winner = np.full(s * s, -1, dtype=np.int64)
        best = np.zeros(s * s, dtype=np.float32)
        low = zz < FLAT_Z
        winner[cell[low]] = pix[low]  # table-level points: any of them will do
        best[cell[low]] = np.maximum(zz[low], 0.0)
        hi = np.flatnonzero(~low)
        np.maximum.at(best, cell[hi], zz[hi])  # hi points are all above the table ones
        top = hi[zz[hi] >= best[cell[hi]]]  # the highest point(s) of each cell
        winner[cell[top]] = pix[top]
        return Projection(winner, best.reshape(s, s))
