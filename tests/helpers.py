"""Helpers shared by the tests: small synthetic scenes with analytic answers, and the
statistics their tolerances come from."""

from __future__ import annotations

import os

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FR1 = os.path.join(REPO, "examples", "tum_fr1_360")  # the bundled TUM frames (repository data)
FLOOR_Y = 1.0  # metres below the camera (world y points down)


def demo_file(name: str) -> str:
    """A file of the demo data shipped inside the package (``mixray/data/desk``)."""
    from mixray.io.bundled import demo_folder

    return str(demo_folder() / name)


def pitched_pose(pitch_deg: float) -> np.ndarray:
    """Camera at the origin, looking down by ``pitch_deg`` (rotation about +x, y down)."""
    a = np.radians(pitch_deg)
    m = np.eye(4)
    # Camera z (forward) tilts towards world +y (down).
    m[:3, :3] = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    return m


def camera_point(capture, u: float, v: float) -> np.ndarray:
    """World point of the real surface seen at pixel (u, v) (pixel centres are integers)."""
    from mixray.render.camera import backproject

    pts = backproject(capture.depth_m, capture.intrinsics)
    p_cam = pts[int(v), int(u)]
    return capture.cam_to_world[:3, :3] @ p_cam + capture.cam_to_world[:3, 3]


def mean_and_tolerance(values, sigmas: float = 4.0):
    """Mean of independent per-pixel values and ``sigmas`` standard errors of it."""
    v = np.asarray(values, np.float64).ravel()
    return v.mean(), sigmas * v.std(ddof=1) / np.sqrt(v.size)


def sphere(center, radius, albedo=(0.0, 0.0, 0.0)):
    from mixray.render.materials import Material
    from mixray.render.virtual import VirtualObject

    return VirtualObject.single(
        {"type": "sphere", "center": list(map(float, center)), "radius": float(radius)},
        Material(albedo=albedo),
        name="sphere",
    )


def rectangle(center, half_size, albedo=(0.8, 0.8, 0.8), rotate=(0, 0, 0), texture=None):
    """Mitsuba rectangle [-1, 1]^2 (normal +z) scaled and placed in the world."""
    from mixray.render.materials import Material
    from mixray.render.virtual import VirtualObject, object_transform

    to_world = object_transform(center, rotate, [half_size[0], half_size[1], 1.0])
    return VirtualObject.single(
        {"type": "rectangle", "to_world": to_world}, Material(albedo=albedo, texture=texture), name="rectangle"
    )


def table_cosine_terms(table, normal):
    """X_k = L_k max(0, n.d_k) / pdf_k (luminance-free: radiance is grey here)."""
    dirs, rad, pdf = table.to_numpy()
    return dirs, rad[:, 0] * np.maximum(dirs @ np.asarray(normal, float), 0) / pdf


def polygon_form_factor(p, normal, vertices) -> float:
    """Form factor from a point ``p`` with unit ``normal`` to a planar polygon (vertices in
    order, all on the side the normal faces): Lambert's contour integral,
    F = (1 / 2 pi) sum over edges of angle(a_i, a_i+1) n . unit(a_i x a_i+1), a_i = v_i - p.
    A Lambertian polygon of radiance L gives the point the irradiance pi L F."""
    a = np.asarray(vertices, float) - np.asarray(p, float)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.roll(a, -1, axis=0)
    g = np.cross(a, b)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    angle = np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0))
    return float(abs(np.sum(angle * (g @ np.asarray(normal, float)))) / (2 * np.pi))


def clip_polygon(vertices, normal, point) -> np.ndarray:
    """The part of a convex polygon on the side of the plane (``point``, ``normal``) that the
    normal points to (Sutherland-Hodgman against one plane)."""
    vertices = np.asarray(vertices, float)
    out = []
    for i in range(len(vertices)):
        a, b = vertices[i], vertices[(i + 1) % len(vertices)]
        da, db = (a - point) @ normal, (b - point) @ normal
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * da / (da - db))
    return np.array(out)


def image_footprint(intr, cam_to_world, width, height, plane_point, plane_normal) -> np.ndarray:
    """The polygon of a real plane that the image shows: where the rays through the image's
    corners (pixel edges, -0.5 and size - 0.5: what the march's nearest-pixel lookup calls
    inside) meet the plane (world metres)."""
    corners = [(-0.5, -0.5), (width - 0.5, -0.5), (width - 0.5, height - 0.5), (-0.5, height - 0.5)]
    o = cam_to_world[:3, 3]
    out = []
    for u, v in corners:
        d = cam_to_world[:3, :3] @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
        t = (np.asarray(plane_point, float) - o) @ plane_normal / (d @ plane_normal)
        assert t > 0, "the image's corner rays must all meet the plane"
        out.append(o + t * d)
    return np.array(out)


def offset_origin(pos, normal, dist):
    """The tracer's ray origin (``tracer.sampling.offset_origin``) in NumPy."""
    return pos + normal * (1e-3 + 1e-3 * dist)[..., None]


# A sun split off the environment (spectrum.detect_sun): one texel of 0.7 degrees in a sky.
SUN_SKY, SUN_RADIANCE = 0.5, 40000.0  # env radiance units
SUN_MAP_SHAPE = (256, 512)
SUN_TEXEL = (42, 300)  # theta = 29.9 degrees from the zenith


def sun_environment():
    from mixray.render.environment import make_environment

    radiance = np.full((*SUN_MAP_SHAPE, 3), SUN_SKY, np.float32)
    radiance[SUN_TEXEL] = SUN_RADIANCE
    return make_environment(radiance)


def texel_solid_angle(row: int, shape=SUN_MAP_SHAPE) -> float:
    h, w = shape
    return float(np.sin(np.pi * (row + 0.5) / h) * (2 * np.pi / w) * (np.pi / h))


SUN_POWER = SUN_RADIANCE * texel_solid_angle(SUN_TEXEL[0])  # the sun texel's L dOmega
P_SUN = SUN_POWER / (SUN_POWER + SUN_SKY * 4 * np.pi)  # its share of the map's power


SCENE_W, SCENE_H = 16, 12  # write_scene's image size


def write_scene(folder, capture=None, envmap=None, obj=None, render=None, extra="", mesh_text=None):
    """A small valid scene in ``folder`` (16 x 12 grey plate 1 m away, a white env.exr, one
    triangle); keyword tables override / extend its fields. Returns the scene file's path."""
    import imageio.v3 as iio

    from mixray.io.images import write_exr

    iio.imwrite(folder / "rgb.png", np.full((SCENE_H, SCENE_W, 3), 128, np.uint8))
    iio.imwrite(folder / "depth.png", np.full((SCENE_H, SCENE_W), 5000, np.uint16))
    write_exr(str(folder / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})
    (folder / "tri.obj").write_text(mesh_text if mesh_text is not None else "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")

    def table(name, fields):
        lines = [f"[{name}]"] + [f"{k} = {v}" for k, v in fields.items()]
        return "\n".join(lines) + "\n"

    cap = {
        "color": '"rgb.png"',
        "depth": '"depth.png"',
        "depth_scale": "5000.0",
        "intrinsics": "[20.0, 20.0, 8.0, 6.0]",
        "exposure": "1.0",
        **(capture or {}),
    }
    env_t = {"path": '"env.exr"', **(envmap or {})}
    obj_t = {"mesh": '"tri.obj"', "translate": "[0, 0, 0.5]", **(obj or {})}
    text = table("capture", cap) + table("envmap", env_t) + table("[object]", obj_t)
    text += table("render", {"aa": 1, "secondary": 1, **(render or {})}) + extra
    path = folder / "scene.toml"
    path.write_text(text)
    return path
