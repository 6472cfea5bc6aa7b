"""Mitsuba's ``perspective`` camera (``src/sensors/perspective.cpp``), vectorised.

Conventions measured in ``../shared/mitsuba/NOTES.md`` §1.1: camera space is +z forward, +x left, +y up;
film coordinates ``(px, py)`` are continuous pixels with (0, 0) at the top-left corner; the ray origin
sits on the near plane.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera"]


@dataclass
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    to_world : ndarray (4, 4)
        Camera-to-world transform; its columns are ``[left, up, forward, origin]`` (no scale).
    x_fov : float
        Horizontal field of view in degrees (every ``fov_axis`` is converted to this by Mitsuba).
    width, height : int
        Rendered image in pixels: the film's crop window (the whole film without one).
    near_clip, far_clip : float
        Clip distances along the forward axis.
    medium : int
        Index into ``Scene.media`` of the medium the camera sits in, or -1.
    film_width, film_height : int
        The whole film (``hdrfilm`` width/height; 0: the image size). Its aspect sets the vertical
        field of view.
    crop_x, crop_y : int
        The crop window's offset in the film (``crop_offset_x/y``): image pixel ``(i, j)`` is film
        pixel ``(crop_x + i, crop_y + j)``, with the film's rays, as Mitsuba renders a crop.
    """

    to_world: np.ndarray
    x_fov: float
    width: int
    height: int
    near_clip: float = 1e-2
    far_clip: float = 1e4
    medium: int = -1
    film_width: int = 0
    film_height: int = 0
    crop_x: int = 0
    crop_y: int = 0

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"camera {name} must be a positive integer (pixels), got {v!r}")
        self.film_width = int(self.film_width or self.width)
        self.film_height = int(self.film_height or self.height)
        if not (0 <= self.crop_x and self.crop_x + self.width <= self.film_width
                and 0 <= self.crop_y and self.crop_y + self.height <= self.film_height):
            raise ValueError(f"crop window {self.width}x{self.height} at ({self.crop_x}, {self.crop_y}) does not lie "
                             f"inside the {self.film_width}x{self.film_height} film")

    @property
    def is_cropped(self) -> bool:
        return (self.width, self.height, self.crop_x, self.crop_y) != (self.film_width, self.film_height, 0, 0)

    @property
    def origin(self) -> np.ndarray:
        return self.to_world[:3, 3].astype(np.float64)

    @property
    def forward(self) -> np.ndarray:
        return self.to_world[:3, 2].astype(np.float64)

    @property
    def aspect(self) -> float:
        return self.film_width / self.film_height

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        tx = np.tan(np.radians(self.x_fov) / 2.0)
        return tx, tx / self.aspect

    def generate_rays(self, px: np.ndarray, py: np.ndarray):
        """Primary rays through continuous image positions (pixels of the crop window).

        Returns
        -------
        o, d : ndarray (n, 3) float64
            Origins on the near plane and unit directions.
        tmax : ndarray (n,)
            Distance to the far plane along each ray.
        """
        tx, ty = self.tan_half_fov
        sx = (self.crop_x + np.asarray(px, np.float64)) / self.film_width
        sy = (self.crop_y + np.asarray(py, np.float64)) / self.film_height
        d_cam = np.stack([-(2.0 * sx - 1.0) * tx, -(2.0 * sy - 1.0) * ty, np.ones_like(sx)], axis=1)
        inv_len = 1.0 / np.sqrt(np.einsum("ij,ij->i", d_cam, d_cam))
        dz = inv_len  # z component of the normalised camera-space direction
        d = (d_cam * inv_len[:, None]) @ self.to_world[:3, :3].T
        o = self.origin[None, :] + d * (self.near_clip / dz)[:, None]
        tmax = self.far_clip / dz - self.near_clip / dz
        return o, d, tmax

    def project(self, p: np.ndarray):
        """World points -> continuous image positions ``(px, py)`` (pixels of the crop window) and
        camera-space depth (for the screen-space radius of path reuse)."""
        R = self.to_world[:3, :3]
        q = (p - self.origin[None, :]) @ R  # camera-space coordinates (left, up, forward)
        tx, ty = self.tan_half_fov
        z = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (1.0 - q[:, 0] / (z * tx)) / 2.0
            sy = (1.0 - q[:, 1] / (z * ty)) / 2.0
        return sx * self.film_width - self.crop_x, sy * self.film_height - self.crop_y, z

    def pixel_footprint(self, depth: np.ndarray) -> np.ndarray:
        """World-space width of one pixel at camera-space ``depth`` (used to turn pixel radii into
        world radii)."""
        tx, _ = self.tan_half_fov
        return 2.0 * tx * np.asarray(depth, np.float64) / self.film_width
