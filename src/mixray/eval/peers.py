"""Mitsuba peer scenes, what bench and eval compare mixray with: the capture's camera as a
Mitsuba sensor, the environment as an emitter, the modified Phong BSDF as a plugin, and the
depth map as a triangle mesh.

Phong: Mitsuba has no modified-Phong BSDF, so ``mixray_phong`` implements the tracer's, f =
k_d / pi + k_s (n + 2) / (2 pi) cos^n(alpha), alpha between the light direction and the
mirror of the view direction, sampled as a mixture of the cosine and the lobe (half and
half: the peers only need to be unbiased).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..render.camera import Intrinsics
from ..render.realgeometry import depth_mesh_arrays, mitsuba_mesh
from ..render.virtual import load_shapes

NEAR_CLIP_M = 0.01  # Mitsuba's rays start on this z plane: its distances are t - near / d_z


def mitsuba_sensor(intr: Intrinsics, cam_to_world: np.ndarray, width: int, height: int, spp: int) -> dict:
    """A Mitsuba perspective sensor whose pixel (i + 0.5, j + 0.5) sees what our camera ray
    through pixel centre (i, j) sees."""
    # OpenCV camera (x right, y down) -> Mitsuba camera (x left, y up): flip x and y.
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    return {
        "type": "perspective",
        "fov_axis": "y",
        "near_clip": NEAR_CLIP_M,
        "fov": float(np.degrees(2 * np.arctan(height / (2 * intr.fy)))),
        "principal_point_offset_x": float((intr.cx + 0.5 - width / 2) / width),
        "principal_point_offset_y": float((intr.cy + 0.5 - height / 2) / height),
        "to_world": mi.ScalarTransform4f((np.asarray(cam_to_world) @ flip).tolist()),
        "film": {
            "type": "hdrfilm",
            "width": width,
            "height": height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": {"type": "independent", "sample_count": spp},
    }


def mitsuba_envmap(environment) -> dict:
    """Mitsuba ``envmap`` emitter of an Environment (Mitsuba's lat-long frame is ours with
    x and y negated)."""
    env_to_world = np.eye(4)
    env_to_world[:3, :3] = environment.env_to_world @ np.diag([-1.0, -1.0, 1.0])
    return {
        "type": "envmap",
        "bitmap": mi.Bitmap(environment.radiance),
        "to_world": mi.ScalarTransform4f(env_to_world.tolist()),
    }


_REGISTERED = False


def register_phong() -> None:
    """Register ``mixray_phong`` with Mitsuba (once per process, after the variant is set)."""
    global _REGISTERED
    if _REGISTERED:
        return

    class PhongBSDF(mi.BSDF):
        """Modified Phong: k_d / pi + k_s (n + 2) / (2 pi) cos^n(alpha), front side only."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            k_d = props.get("k_d", mi.ScalarColor3f(0.5))  # a colour, or a texture (looked up at hits)
            self.k_d = k_d if isinstance(k_d, mi.Texture) else mi.Color3f(k_d)
            self.k_s = mi.Color3f(props.get("k_s", mi.ScalarColor3f(0.5)))
            self.exponent = float(props.get("exponent", 32.0))
            self.lobe_probability = float(props.get("lobe_probability", 0.5))
            flags = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [flags]
            self.m_flags = flags

        def _lobe(self, wi, wo):
            mirror = mi.Vector3f(-wi.x, -wi.y, wi.z)  # local frame: the normal is +z
            return dr.power(dr.maximum(dr.dot(mirror, wo), 0.0), self.exponent), mirror

        def _value_pdf(self, si, wo, active):
            cos_o = mi.Frame3f.cos_theta(wo)
            front = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (cos_o > 0)
            lobe, _ = self._lobe(si.wi, wo)
            k_d = self.k_d.eval(si, active) if isinstance(self.k_d, mi.Texture) else self.k_d
            f = k_d / np.pi + self.k_s * ((self.exponent + 2) / (2 * np.pi) * lobe)
            pdf = (1 - self.lobe_probability) * cos_o / np.pi + self.lobe_probability * (self.exponent + 1) / (
                2 * np.pi
            ) * lobe
            return dr.select(front, f * cos_o, 0.0), dr.select(front, pdf, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            _, mirror = self._lobe(si.wi, si.wi)
            cos_a = dr.power(sample2.x, 1.0 / (self.exponent + 1.0))
            sin_a = dr.sqrt(dr.maximum(1.0 - cos_a * cos_a, 0.0))
            phi = 2 * np.pi * sample2.y
            d_lobe = mi.Frame3f(mirror).to_world(mi.Vector3f(sin_a * dr.cos(phi), sin_a * dr.sin(phi), cos_a))
            wo = dr.normalize(
                dr.select(sample1 < self.lobe_probability, d_lobe, mi.warp.square_to_cosine_hemisphere(sample2))
            )
            value, pdf = self._value_pdf(si, wo, active)
            bs = mi.BSDFSample3f()
            bs.wo, bs.pdf, bs.eta = wo, pdf, 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.GlossyReflection)
            bs.sampled_component = mi.UInt32(0)
            ok = active & (pdf > 0)
            return bs, dr.select(ok, value / dr.maximum(pdf, 1e-12), 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, active)[0]

        def pdf(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, active)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"PhongBSDF[exponent={self.exponent}]"

    mi.register_bsdf("mixray_phong", lambda props: PhongBSDF(props))
    _REGISTERED = True


def material_bsdf(material) -> dict:
    """Mitsuba BSDF of a virtual.Material: ``diffuse`` or the ``mixray_phong`` plugin."""
    if not material.glossy:
        return material.bsdf_dict()
    register_phong()
    return {
        "type": "mixray_phong",
        "k_d": material.reflectance_dict(),
        "k_s": {"type": "rgb", "value": list(material.specular)},
        "exponent": float(material.exponent),
    }


def depth_mesh(capture, depth_filled_m: np.ndarray, albedo: np.ndarray | None = None, max_edge_ratio: float = 0.05):
    """The filled depth map (H x W, metres) of ``capture`` as a Mitsuba triangle mesh (world
    frame, cut at depth edges: ``realgeometry.depth_mesh_arrays``), diffuse with ``albedo``
    per pixel (H x W x 3 in [0, 1]; None: L_cam / max, a plausible guess that only has to
    cost what a real estimate costs)."""
    vertices, faces = depth_mesh_arrays(depth_filled_m, capture.intrinsics, capture.cam_to_world, max_edge_ratio)
    if albedo is None:
        color = capture.color.reshape(-1, 3)
        albedo = color / max(float(color.max()), 1e-6)
    mesh = mitsuba_mesh("real_world", vertices, faces, vertex_color=np.asarray(albedo, np.float32).reshape(-1, 3))
    mesh.set_bsdf(mi.load_dict({"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}))
    return mesh


def peer_scene(
    scene,
    depth_filled_m: np.ndarray,
    spp: int = 16,
    albedo: np.ndarray | None = None,
    objects: bool = True,
    planes=(),
    max_depth: int = 3,
):
    """The Mitsuba peer of a scene (``io.scene_file.Scene``) as mixray knows it: the filled
    depth map as a mesh (``depth_mesh``), the virtual objects (unless ``objects`` is False),
    ``planes`` ((vertices, triangles, RGB albedo): hybrid mode's extended planes where the
    tracer meets them, ``RealGeometry.plane_meshes``, two-sided as there), the environment,
    Mitsuba ``path`` at ``max_depth`` (3: the bench's peer; -1: every bounce, as
    ``eval.same_input`` runs it against a truth of every bounce),
    seen by the capture's pinhole camera. The one builder of the peer for ``bench`` (its
    timings), ``eval.same_input`` and ``scripts/peer_render.py``."""
    intr, (h, w) = scene.capture.intrinsics, scene.capture.shape
    shapes = {f"object_{i}_{k}": shape for i, o in enumerate(scene.objects) for k, shape in enumerate(load_shapes(o))}
    quads = {}
    for i, (vertices, faces, rgb) in enumerate(planes):
        if len(faces):
            quads[f"plane_{i}"] = mesh = mitsuba_mesh(f"plane_{i}", vertices, faces)
            reflectance = {"type": "rgb", "value": [float(x) for x in rgb]}
            mesh.set_bsdf(mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}))
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": max_depth},
            "sensor": mitsuba_sensor(intr, scene.capture.cam_to_world, w, h, spp),
            "env": mitsuba_envmap(scene.environment),
            "real": depth_mesh(scene.capture, depth_filled_m, albedo),
            **quads,
            **(shapes if objects else {}),
        }
    )


def render_with_aovs(
    mts_scene, spp: int, seed: int = 0, max_depth: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(colour, albedo, shading normal), each H x W x 3 float32, of one Mitsuba ``path`` render
    (at ``max_depth``, as ``peer_scene``'s) with the AOVs OIDN takes as auxiliary images."""
    aov = mi.load_dict(
        {"type": "aov", "aovs": "albedo:albedo,nn:sh_normal", "integrator": {"type": "path", "max_depth": max_depth}}
    )
    image = np.array(mi.render(mts_scene, integrator=aov, spp=spp, seed=seed), np.float32)
    return tuple(np.ascontiguousarray(image[..., k : k + 3]) for k in (0, 3, 6))


def oidn(color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None) -> np.ndarray:
    """Intel Open Image Denoise on an HDR ``color`` image, with the auxiliary images where given
    (treated as clean: ``clean_aux``)."""
    import pyoidn

    aux = [np.ascontiguousarray(x, np.float32) for x in (albedo, normal) if x is not None]
    return pyoidn.denoise(np.ascontiguousarray(color, np.float32), *aux, hdr=True, clean_aux=bool(aux))
