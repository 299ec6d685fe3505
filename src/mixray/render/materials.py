"""Materials of virtual objects, and the mapping of glTF's metallic-roughness onto them.

Reflectance per colour channel, unitless:
* ``diffuse``: Lambertian, albedo k_d (constant, or a UV texture).
* ``phong``: k_d / pi + k_s (n + 2) / (2 pi) cos^n(alpha), the energy-normalised modified
  Phong lobe, alpha the angle between the incident direction and the mirror direction of
  the view vector. The diffuse part goes to the irradiance buffers, the lobe to the glossy
  radiance buffer, whose filter needs a map and a band per exponent: so each material has
  one constant exponent, and exponents that come from assets are quantised
  (``quantise_exponent``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MATERIAL_TYPES = ("diffuse", "phong")

# glTF metallic-roughness -> Phong (docs/assets.md): alpha = roughness^2, n = 2 / alpha^2 - 2
# (the Phong exponent whose lobe matches a Beckmann lobe of width alpha, Walter et al. 2007).
DIELECTRIC_F0 = 0.04  # glTF's specular reflectance of a non-metal at normal incidence
MIN_EXPONENT = 4.0  # below this the lobe is nearly as wide as a cosine: treated as diffuse
MAX_EXPONENT = 1024.0  # the narrowest lobe the filter's glossy band is derived for


@dataclass
class Material:
    """``texture``: an image file (sRGB-decoded by Mitsuba) or an H x W x 3 float32 array of
    linear k_d; it replaces ``albedo`` when given."""

    type: str = "diffuse"
    albedo: tuple = (0.8, 0.8, 0.8)
    texture: str | np.ndarray | None = None
    exponent: float = 32.0
    specular: tuple = (0.0, 0.0, 0.0)

    @property
    def glossy(self) -> bool:
        return self.type == "phong" and max(self.specular) > 0

    def reflectance_dict(self) -> dict:
        """Mitsuba texture of k_d: a bitmap (file or linear array) or a constant RGB."""
        if isinstance(self.texture, np.ndarray):
            import mitsuba as mi

            return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(self.texture, np.float32)), "raw": True}
        if self.texture:
            return {"type": "bitmap", "filename": self.texture, "raw": False}
        return {"type": "rgb", "value": [float(c) for c in self.albedo]}

    def bsdf_dict(self) -> dict:
        """Mitsuba diffuse BSDF carrying k_d (its reflectance is looked up at hits)."""
        return {"type": "diffuse", "reflectance": self.reflectance_dict()}


def quantise_exponent(n: float) -> float:
    """The power of two nearest to ``n`` in log scale, within [MIN_EXPONENT, MAX_EXPONENT]."""
    return float(2.0 ** round(math.log2(min(max(n, MIN_EXPONENT), MAX_EXPONENT))))


def roughness_exponent(roughness: float) -> float:
    """Phong exponent n = 2 / alpha^2 - 2 of a glTF perceptual roughness (alpha = roughness^2);
    +inf for roughness 0."""
    alpha = max(float(roughness), 0.0) ** 2
    return math.inf if alpha == 0 else 2.0 / alpha**2 - 2.0


@dataclass
class MetallicRoughness:
    """glTF 2.0 ``pbrMetallicRoughness`` of one primitive: ``base_color`` (linear RGB
    factor), ``base_texture`` (H x W x 3 linear float32, already times the factor, or None),
    ``metallic`` and ``roughness`` in [0, 1] (constants: textures averaged by the reader)."""

    base_color: tuple = (1.0, 1.0, 1.0)
    base_texture: np.ndarray | None = None
    metallic: float = 1.0
    roughness: float = 1.0


def from_metallic_roughness(pbr: MetallicRoughness) -> Material:
    """An energy-conserving Material for a glTF metallic-roughness description.

    Rough surfaces (n < MIN_EXPONENT) are Lambertian with k_d = base colour. Otherwise
    k_s = F0 (1 - m) + m b and k_d = (1 - F0)(1 - m) b, so k_d + k_s <= 1 in every channel
    for b <= 1; n is the quantised ``roughness_exponent``. A textured metal's k_s takes
    the texture's mean colour (Phong's k_s is one constant per material)."""
    b = np.clip(np.asarray(pbr.base_color, np.float64), 0.0, 1.0)
    m = float(np.clip(pbr.metallic, 0.0, 1.0))
    n = roughness_exponent(pbr.roughness)
    if n < MIN_EXPONENT:
        return Material(type="diffuse", albedo=tuple(b), texture=pbr.base_texture)
    mean_b = b if pbr.base_texture is None else np.clip(pbr.base_texture.reshape(-1, 3).mean(axis=0), 0.0, 1.0)
    k_s = DIELECTRIC_F0 * (1.0 - m) + m * mean_b
    k_d_scale = (1.0 - DIELECTRIC_F0) * (1.0 - m)
    texture = None if pbr.base_texture is None else (pbr.base_texture * k_d_scale).astype(np.float32)
    return Material(
        type="phong",
        albedo=tuple(float(c) for c in b * k_d_scale),
        texture=texture,
        exponent=quantise_exponent(n),
        specular=tuple(float(c) for c in k_s),
    )
