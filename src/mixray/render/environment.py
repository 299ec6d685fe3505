"""Environment stage: the HDR environment map, its orientation and its importance sampling.

Equirectangular (lat-long) image, ``u`` (column) and ``v`` (row) in [0, 1]. In the
environment frame, polar angle theta = pi * v is measured from "up" = -y (OpenCV world:
y points down) and azimuth phi = 2 pi (u - 1/2) from +z towards +x::

    d_env = (sin(theta) sin(phi), -cos(theta), sin(theta) cos(phi))

so the top row is the zenith and the image centre looks along +z. ``env_to_world`` maps
the environment frame to the world frame. ``radiance`` is in environment radiance units.

Sampling (paper Sec. 5.2, supplementary Sec. 1.1): a piecewise-constant density over the
texels proportional to luminance * sin(theta), a density over solid angle; a table of 4096
samples is drawn from it once per map, stratified over the inverse CDF, and the tracer
takes table entries by stratified numbers. Where the map has a sun (``spectrum.detect_sun``)
the table gives it whole strata of each pixel's samples (``EnvSampler.table``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError
from ..io.images import read_linear_rgb
from .camera import rotate

TABLE_SIZE = 4096
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)  # Rec. 709


def sun_texels(radiance: np.ndarray, sun_luminance: float) -> np.ndarray:
    """H x W mask of a map's sun: texels of at least ``sun_luminance`` (env units)."""
    return radiance @ LUMINANCE >= sun_luminance


def euler_xyz_matrix(degrees) -> np.ndarray:
    """3x3 rotation for XYZ Euler angles in degrees (x first, then y, then z; fixed axes)."""
    ax, ay, az = np.radians(np.asarray(degrees, dtype=np.float64))
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def up_yaw_matrix(up, yaw_degrees: float = 0.0) -> np.ndarray:
    """3x3 env-to-world rotation that puts the map's zenith (-y in the environment frame) on
    the world direction ``up`` (need not be unit length), after turning the map by
    ``yaw_degrees`` about its own up axis, right-handed (the image centre, env +z, turns
    towards env -x).
    For worlds that are not y-down, such as TUM's motion-capture frame (z up)."""
    b = np.asarray(up, dtype=np.float64)
    b = b / np.linalg.norm(b)
    a = np.array([0.0, -1.0, 0.0])
    yaw = euler_xyz_matrix((0.0, -yaw_degrees, 0.0))  # about -y (up), right-handed
    axis, cos = np.cross(a, b), float(np.dot(a, b))
    if np.linalg.norm(axis) < 1e-9:  # parallel or opposite: any perpendicular axis
        align = np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        align = np.eye(3) + k + k @ k / (1.0 + cos)  # Rodrigues, rotating a onto b
    return align @ yaw


@dataclass
class Environment:
    radiance: np.ndarray  # H x W x 3 float32, env radiance units (scale applied)
    env_to_world: np.ndarray  # 3 x 3 rotation
    path: str | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.radiance.shape[:2]

    def cache_key(self) -> tuple:
        """What set-up derived from the map depends on (``io.cache``)."""
        return (self.radiance, np.asarray(self.env_to_world, np.float64))


def validate_radiance(radiance: np.ndarray, path=None, fld="envmap.path") -> None:
    if radiance.ndim != 3 or radiance.shape[2] != 3 or radiance.shape[0] < 2 or radiance.shape[1] < 2:
        raise InputError(path, fld, f"expected an RGB lat-long image, got shape {radiance.shape}")
    bad = ~np.isfinite(radiance)
    if bad.any():
        r, c, _ = np.argwhere(bad)[0]
        raise InputError(
            path, fld, f"radiance has {int(bad.any(axis=2).sum())} NaN/Inf texels (first at row {r}, column {c})"
        )
    if radiance.min() < 0:
        raise InputError(path, fld, f"radiance has negative values (min {radiance.min():g})")
    if float(radiance.max()) <= 0:
        raise InputError(path, fld, "radiance is zero everywhere")


def make_environment(radiance: np.ndarray, rotation=(0, 0, 0), scale: float = 1.0, path=None) -> Environment:
    """Environment from a lat-long radiance array (validated), oriented and scaled;
    ``rotation``: XYZ Euler degrees or a 3x3 env-to-world matrix."""
    radiance = np.asarray(radiance, dtype=np.float32)
    if radiance.ndim == 3 and radiance.shape[2] > 3:
        radiance = radiance[..., :3]
    validate_radiance(radiance, path)
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(path, "envmap.scale", f"scale must be a positive number, got {scale}")
    rotation = np.asarray(rotation, dtype=np.float64)
    env_to_world = rotation if rotation.shape == (3, 3) else euler_xyz_matrix(rotation)
    return Environment(radiance * np.float32(scale), env_to_world, path)


class LDRPanoramaWarning(UserWarning):
    """An environment map from an integer-coded (display-referred) image."""


def load_environment(path: str, rotation=(0, 0, 0), scale: float = 1.0) -> Environment:
    """Read an equirectangular radiance map: .hdr / .exr as stored, or an 8/16-bit panorama
    (PNG, JPEG) sRGB-decoded, with a warning that its light is clipped at white."""
    radiance, clipped = read_linear_rgb(path, "envmap.path")
    if clipped:
        warnings.warn(
            f"{path}: envmap.path: an 8/16-bit panorama clips the light at white (the sun and bright "
            "sources lose their energy); use an .hdr or .exr map for correct lighting",
            LDRPanoramaWarning,
            stacklevel=2,
        )
    return make_environment(radiance, rotation, scale, path)


def constant_environment(radiance_rgb=(1.0, 1.0, 1.0), size=(32, 64)) -> Environment:
    """A uniform environment (for furnace tests)."""
    img = np.ones((*size, 3), np.float32) * np.asarray(radiance_rgb, np.float32)
    return make_environment(img)


def latlong_to_direction(u, v):
    """Environment-frame unit direction for lat-long coordinates (numpy or Dr.Jit arrays)."""
    m = np if isinstance(u, np.ndarray) else dr
    theta, phi = np.pi * v, 2 * np.pi * (u - 0.5)
    st, ct, sp, cp = m.sin(theta), m.cos(theta), m.sin(phi), m.cos(phi)
    return st * sp, -ct, st * cp


class EnvSampler:
    """Dr.Jit importance sampler of an Environment (luminance x sin(theta) texel density)."""

    def __init__(self, env: Environment):
        self.env = env
        h, w = env.shape
        self.height, self.width = h, w
        sin_theta = np.sin(np.pi * (np.arange(h) + 0.5) / h).astype(np.float32)
        weight = (env.radiance @ LUMINANCE) * sin_theta[:, None]
        # A floor keeps every texel with light reachable (coloured texels of ~0 luminance).
        weight = weight + 1e-6 * float(weight.mean()) * (env.radiance.max(axis=2) > 0)
        self.weight = weight.ravel().astype(np.float32)
        self.distribution = mi.DiscreteDistribution(mi.Float(self.weight))
        flat = env.radiance.reshape(-1, 3)
        self.texels = mi.Color3f(mi.Float(flat[:, 0]), mi.Float(flat[:, 1]), mi.Float(flat[:, 2]))
        dr.eval(self.texels)

    def sample(self, u_texel, u_x, u_y, distribution=None):
        """Draw directions: returns (dir_world, radiance L (env units), pdf per steradian).
        ``distribution``: over the texels, by default the whole map's; one over a part's
        texels (the weights masked to it) gives the pdf conditional on that part."""
        index, _, pmf = (distribution or self.distribution).sample_reuse_pmf(u_texel)
        row = index // self.width
        col = index - row * self.width
        u = (mi.Float(col) + u_x) / self.width
        v = (mi.Float(row) + u_y) / self.height
        dx, dy, dz = latlong_to_direction(u, v)
        sin_theta = dr.maximum(dr.sqrt(dr.maximum(dx * dx + dz * dz, 0.0)), 1e-7)
        pdf = pmf * (self.width * self.height) / (2.0 * np.pi * np.pi * sin_theta)
        d_world = rotate(self.env.env_to_world, mi.Vector3f(dx, dy, dz))
        radiance = dr.gather(mi.Color3f, self.texels, index)
        return d_world, radiance, pdf

    def draw(self, rng, u=None):
        """Samples from the continuous density: ``u`` (uniform on [0, 1), e.g. stratified)
        picks the texel by its CDF, ``rng`` the rest."""
        return self.sample(rng.next_float32() if u is None else u, rng.next_float32(), rng.next_float32())

    def table(
        self, size: int = TABLE_SIZE, seed: int = 0, sun_luminance: float | None = None, strata: int = 16
    ) -> EnvTable:
        """Precompute ``size`` importance samples (stratified in the texel CDF).

        With ``sun_luminance``, the sun's texels (``sun_texels``) take the first
        round(P_sun strata) / strata of the entries, drawn from their own density (P_sun:
        their share of the sampling weight), the rest the others, and each entry's pdf is
        that of this mixture. A pixel whose ``strata`` samples take one stratum each of the
        entries (``tracer.sampling.interleaved_strata``) then draws the same number of sun
        samples every time, so its estimate has no noise from how many it happened to get."""
        if sun_luminance is None:
            d, radiance, pdf = self._stratified(size, mi.PCG32(size, initstate=seed))
            dr.eval(d, radiance, pdf)
            return EnvTable(d, radiance, pdf, size, self)
        sun = sun_texels(self.env.radiance, sun_luminance).ravel()
        p_sun = float(self.weight[sun].sum() / self.weight.sum())
        n_sun = size * min(max(round(p_sun * strata), 1), strata - 1) // strata
        entries = []
        for part, (mask, count) in enumerate(((sun, n_sun), (~sun, size - n_sun))):
            d, radiance, pdf = self._stratified(
                count,
                mi.PCG32(count, initstate=seed, initseq=part),
                mi.DiscreteDistribution(mi.Float(self.weight * mask)),
            )
            entries.append((d, radiance, pdf * (count / size)))  # the mixture's pdf
        d, radiance, pdf = (_concat(a, b) for a, b in zip(*entries))
        dr.eval(d, radiance, pdf)
        # The mixture's pdf relative to the whole map's density, per texel (for MIS lookups).
        scale = np.where(sun, n_sun / size / p_sun, (size - n_sun) / size / (1.0 - p_sun))
        return EnvTable(d, radiance, pdf, size, self, mi.Float(scale.astype(np.float32)))

    def _stratified(self, count: int, rng, distribution=None):
        """``count`` samples, one per stratum of ``distribution``'s CDF; ``rng``: ``count`` lanes."""
        u = dr.minimum((mi.Float(dr.arange(mi.UInt32, count)) + rng.next_float32()) / count, 1 - 2**-24)
        return self.sample(u, rng.next_float32(), rng.next_float32(), distribution)

    def _texel(self, d_world):
        """Texel index and sin(theta) along world directions (nearest texel)."""
        d = rotate(self.env.env_to_world.T, d_world)
        theta = dr.acos(dr.clip(-d.y, -1.0, 1.0))
        phi = dr.atan2(d.x, d.z)
        col = dr.clip(mi.Int32(dr.floor((phi / (2 * np.pi) + 0.5) * self.width)), 0, self.width - 1)
        row = dr.clip(mi.Int32(dr.floor(theta / np.pi * self.height)), 0, self.height - 1)
        return mi.UInt32(row * self.width + col), dr.maximum(dr.sin(theta), 1e-7)

    def eval(self, d_world):
        """Radiance (env units) seen along world directions (nearest texel)."""
        return self.lookup(d_world)[0]  # the unused pdf is never computed (lazy evaluation)

    def lookup(self, d_world):
        """(radiance (env units), pdf per steradian of ``sample``) along world directions."""
        index, sin_theta = self._texel(d_world)
        pmf = self.distribution.eval_pmf_normalized(index)
        return dr.gather(mi.Color3f, self.texels, index), pmf * (self.width * self.height) / (
            2.0 * np.pi * np.pi * sin_theta
        )


def _concat(a, b):
    """Dr.Jit arrays a then b; 3-vectors per component (dr.concat takes flat arrays)."""
    return type(a)(*(dr.concat([a[i], b[i]]) for i in range(3))) if dr.depth_v(a) > 1 else dr.concat([a, b])


@dataclass
class EnvTable:
    """The precomputed importance samples: world directions, radiance, solid-angle pdf."""

    direction: object  # mi.Vector3f
    radiance: object  # mi.Color3f, env units
    pdf: object  # mi.Float, 1/sr
    size: int
    density: EnvSampler  # the continuous density the entries were drawn from
    texel_scale: object = None  # mi.Float per texel: the entries' density over ``density``'s (split tables)

    def lookup(self, d_world):
        """(radiance, pdf per steradian) of the density the table approximates (for MIS)."""
        radiance, pdf = self.density.lookup(d_world)
        if self.texel_scale is None:
            return radiance, pdf
        return radiance, pdf * dr.gather(mi.Float, self.texel_scale, self.density._texel(d_world)[0])

    def to_numpy(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(directions N x 3, radiance N x 3, pdf N) as NumPy arrays."""

        def cols(v):
            return np.stack([np.asarray(v[i], np.float64) for i in range(3)], -1)

        return cols(self.direction), cols(self.radiance), np.asarray(self.pdf, np.float64)

    def draw(self, rng, u=None):
        """get_importance_sample: the table entry at ``u`` (uniform on [0, 1), e.g.
        stratified; entries are in CDF order), or at a fresh number of ``rng``."""
        index = dr.minimum(mi.UInt32((rng.next_float32() if u is None else u) * self.size), self.size - 1)
        return (
            dr.gather(mi.Vector3f, self.direction, index),
            dr.gather(mi.Color3f, self.radiance, index),
            dr.gather(mi.Float, self.pdf, index),
        )
