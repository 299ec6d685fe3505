"""Real geometry beyond the screen: the depth map as triangles cut at depth edges, and the
dominant planes of the real-world map continued past the frame, ray traced by Mitsuba
(Embree on a CPU, OptiX on a GPU) where the screen-space march cannot answer.

Modes (``[render] real_geometry``):

* ``"screen"``: the screen-space march alone (``RealWorldMap.march``), as in the paper;
* ``"mesh"``: the depth mesh (and the planes) alone;
* ``"hybrid"``: the march's hit is accepted; where it misses (the ray left the image, went
  behind the camera, or passed behind the visible surfaces by more than their thickness),
  the ray is traced against the depth mesh and the planes if it leaves a virtual surface
  (a virtual pixel's secondary rays, a virtual hit's shadow and bounce rays) or meets one
  (a real pixel's ray that a virtual object blocks: whether a real occluder comes first
  decides E_rv - E_r there). A real pixel's other rays keep the march's answer: they count
  alike in E_rv and E_r, whose ratio is the composite, so a real occluder the march misses
  on them largely cancels.

Planes (``[render] extend_planes``) stand only for real geometry the camera did not see: a
plane hit counts where it projects outside the image, behind the camera, or behind the
visible surface at its pixel by more than the march's thickness; elsewhere the depth map
answers. A plane's radiance is the mean of its visible part (camera image / exposure).
A real hit's radiance is the camera image at the pixel the hit projects to where it lies on
the visible surface, else its plane's mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .camera import backproject, transform_point
from .device import device_copy

REAL_GEOMETRY_MODES = ("screen", "mesh", "hybrid")


@dataclass
class GeometrySettings:
    """Real geometry beyond the screen (``[render] real_geometry``, ``extend_planes``)."""

    mode: str = "hybrid"
    extend_planes: bool = True
    max_edge_ratio: float = 0.05  # a triangle edge longer than this x its depth per pixel crosses a depth edge: cut
    mesh_stride_px: int = 2  # the depth mesh's vertices every this many pixels
    max_planes: int = 4
    plane_distance_m: float = 0.015  # RANSAC inlier distance
    plane_min_fraction: float = 0.08  # a plane holds at least this share of the pixels
    plane_growth: float = 3.0  # a plane's visible rectangle, grown by this factor about its centre
    min_distance_m: float = 0.03  # mesh hits nearer than this along the ray are the ray's own surface


def mode_label(geometry: GeometrySettings) -> str:
    """``screen``, ``hybrid``, ``hybrid+planes``, ...: a real-geometry mode as --real-geometry names it."""
    return geometry.mode + ("+planes" if geometry.extend_planes else "")


def parse_modes(text: str) -> list[GeometrySettings]:
    """``screen,hybrid+planes`` -> the GeometrySettings of each; ValueError naming a bad one."""
    modes = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        mode, _, planes = part.partition("+")
        if mode not in REAL_GEOMETRY_MODES or planes not in ("", "planes"):
            raise ValueError(f"unknown mode {part!r}: use one of {list(REAL_GEOMETRY_MODES)}, each optionally +planes")
        modes.append(GeometrySettings(mode=mode, extend_planes=bool(planes)))
    if not modes:
        raise ValueError("no mode given")
    return modes


def depth_mesh_arrays(depth_m: np.ndarray, intr, cam_to_world: np.ndarray, max_edge_ratio: float, stride: int = 1):
    """(world vertices V x 3 float32 in metres, faces F x 3 uint32): the hole-free z-depth map
    as two triangles per quad of a vertex grid every ``stride`` pixels (the last row and
    column always in it; vertices in row-major order), without the triangles whose longest
    edge exceeds ``max_edge_ratio`` x their nearest depth per pixel of their quad's spacing
    (depth edges)."""
    h, w = depth_m.shape
    rows = np.unique(np.r_[np.arange(0, h, stride), h - 1])
    cols = np.unique(np.r_[np.arange(0, w, stride), w - 1])
    grid = backproject(depth_m, intr)[np.ix_(rows, cols)].astype(np.float32)  # edges keep their length posed
    depth_m = depth_m[np.ix_(rows, cols)]
    p = grid.reshape(-1, 3) @ cam_to_world[:3, :3].T.astype(np.float32) + cam_to_world[:3, 3].astype(np.float32)
    h, w = depth_m.shape
    limit = max_edge_ratio * np.maximum.outer(np.diff(rows), np.diff(cols))  # per quad, for its pixel spacing

    def length(a, b):
        return np.sqrt(np.sum((a - b) ** 2, axis=-1))

    # A quad's corners a (top left), b (top right), c (bottom left), d (bottom right); its
    # triangles are (a, c, b) and (b, c, d), sharing the diagonal b-c.
    a, b, c, d = grid[:-1, :-1], grid[:-1, 1:], grid[1:, :-1], grid[1:, 1:]
    top, bottom, left, right, diagonal = length(a, b), length(c, d), length(a, c), length(b, d), length(b, c)
    za, zb, zc, zd = depth_m[:-1, :-1], depth_m[:-1, 1:], depth_m[1:, :-1], depth_m[1:, 1:]
    z_bc = np.minimum(zb, zc)
    keep_first = np.maximum(np.maximum(left, diagonal), top) < limit * np.minimum(za, z_bc)
    keep_second = np.maximum(np.maximum(diagonal, bottom), right) < limit * np.minimum(zd, z_bc)
    idx = np.arange(h * w, dtype=np.uint32).reshape(h, w)
    ia, ib, ic, id_ = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate(
        [
            np.stack([ia[keep_first], ic[keep_first], ib[keep_first]], 1),
            np.stack([ib[keep_second], ic[keep_second], id_[keep_second]], 1),
        ]
    )
    return p.astype(np.float32), faces.astype(np.uint32)


def mitsuba_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, vertex_color: np.ndarray | None = None):
    """A Mitsuba triangle mesh of ``vertices`` (V x 3, metres) and ``faces`` (F x 3), with a
    ``vertex_color`` attribute (V x 3) where given."""
    mesh = mi.Mesh(name, len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=False)
    if vertex_color is not None:
        mesh.add_attribute("vertex_color", 3, np.asarray(vertex_color).ravel().tolist())
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    params.update()
    return mesh


@dataclass
class Plane:
    """A dominant real plane: unit ``normal`` (world, towards the camera), its rectangle's
    ``centre`` (world metres), in-plane unit ``axes`` (2 x 3) and ``half_extent`` (2,
    metres, grown), and the mean ``radiance`` (env units) of its visible part."""

    normal: np.ndarray
    centre: np.ndarray
    axes: np.ndarray
    half_extent: np.ndarray
    radiance: np.ndarray
    inlier_fraction: float

    def to_world(self) -> np.ndarray:
        """Mitsuba ``rectangle`` to_world: local [-1, 1]^2 x {0}, normal +z, onto the plane."""
        m = np.eye(4)
        m[:3, 0] = self.axes[0] * self.half_extent[0]
        m[:3, 1] = self.axes[1] * self.half_extent[1]
        m[:3, 2] = self.normal
        m[:3, 3] = self.centre
        return m


def ransac_plane(points: np.ndarray, distance_m: float, iterations: int, rng: np.random.Generator):
    """(unit normal, offset, inlier indices) of the plane p . n + offset = 0 that RANSAC finds
    among ``points`` (N x 3, metres): of ``iterations`` planes through 3 random points, the one
    with the most points within ``distance_m`` (the first of equals), refitted to those points
    by least squares, with the points within ``distance_m`` of the refit; None where no three
    drawn points span a plane. Whole arrays at once: Open3D's ``segment_plane`` does the
    same, but importing Open3D takes 0.7 s of a single frame's command."""
    a, b, c = (points[rng.integers(0, len(points), iterations)] for _ in range(3))
    normal = np.cross(b - a, c - a)
    length = np.linalg.norm(normal, axis=1)
    proper = length > 1e-9  # three distinct, not collinear points
    if not proper.any():
        return None
    normal = normal[proper] / length[proper, None]
    offset = -np.einsum("ij,ij->i", normal, a[proper])
    p32, n32, o32 = points.astype(np.float32), normal.astype(np.float32), offset.astype(np.float32)
    counts = np.concatenate(
        [
            (np.abs(p32 @ n32[k : k + 64].T + o32[k : k + 64]) < distance_m).sum(axis=0)
            for k in range(0, len(normal), 64)  # 64 candidates at a time: bounded memory
        ]
    )
    best = int(np.argmax(counts))
    inliers = np.flatnonzero(np.abs(points @ normal[best] + offset[best]) < distance_m)
    centroid = points[inliers].mean(axis=0)
    refit = np.linalg.svd(points[inliers] - centroid, full_matrices=False)[2][2]
    return refit, float(-refit @ centroid), np.flatnonzero(np.abs((points - centroid) @ refit) < distance_m)


def dominant_planes(
    points_world: np.ndarray, radiance: np.ndarray, camera_pos: np.ndarray, settings: GeometrySettings, seed: int = 0
) -> list[Plane]:
    """Up to ``settings.max_planes`` planes found one after the other by RANSAC
    (``ransac_plane``, 500 candidates, seeded) among ``points_world`` (N x 3, metres;
    ``radiance`` N x 3, env units), each holding at least ``plane_min_fraction`` of the
    points; each plane's rectangle spans its inliers along their principal axes (1st to 99th
    percentile), grown by ``plane_growth`` about its centre."""
    rng = np.random.default_rng(seed)
    points_world = np.asarray(points_world, np.float64)
    remaining = np.arange(len(points_world))
    planes = []
    while len(planes) < settings.max_planes and len(remaining) >= max(
        3, settings.plane_min_fraction * len(points_world)
    ):
        fit = ransac_plane(points_world[remaining], settings.plane_distance_m, 500, rng)
        if fit is None or len(fit[2]) < settings.plane_min_fraction * len(points_world):
            break
        normal, offset, inliers = fit
        chosen = remaining[inliers]
        pts = points_world[chosen]
        in_plane = pts - np.outer(pts @ normal + offset, normal)
        if np.dot(camera_pos - in_plane.mean(axis=0), normal) < 0:
            normal = -normal
        mean = in_plane.mean(axis=0)
        _, _, vt = np.linalg.svd(in_plane - mean, full_matrices=False)
        axes = np.stack([vt[0], np.cross(normal, vt[0])])
        coords = (in_plane - mean) @ axes.T
        lo, hi = np.percentile(coords, 1, axis=0), np.percentile(coords, 99, axis=0)  # stray inliers ignored
        centre = mean + ((lo + hi) / 2) @ axes
        planes.append(
            Plane(
                normal,
                centre,
                axes,
                (hi - lo) / 2 * settings.plane_growth,
                radiance[chosen].mean(axis=0),
                len(chosen) / len(points_world),
            )
        )
        remaining = np.setdiff1d(remaining, chosen, assume_unique=True)
    return planes


# A plane's row in the plane table: unit normal n and offset (p . n + offset = 0), rectangle
# centre, axes over half extents (a point's coordinates along them lie in [-1, 1] on the
# rectangle) and mean radiance; a row of zeros (n = 0) is met by no ray.
PLANE_COLUMNS = {"normal": 0, "offset": 3, "centre": 4, "axis_u": 7, "axis_v": 10, "radiance": 13}
PLANE_ROW = 16
PLANE_MESH_CELLS = 96  # a plane mesh's squares per side (``RealGeometry.plane_meshes``)


def plane_table(planes: list[Plane], rows: int):
    """The planes as one device array of ``rows`` rows, zero rows after the last plane, so
    that every frame traces the same kernels whatever its number of planes."""
    table = np.zeros((rows, PLANE_ROW), np.float32)
    for k, pl in enumerate(planes):
        values = {
            "normal": pl.normal,
            "offset": [-pl.normal @ pl.centre],
            "centre": pl.centre,
            "axis_u": pl.axes[0] / pl.half_extent[0],
            "axis_v": pl.axes[1] / pl.half_extent[1],
            "radiance": pl.radiance,
        }
        for name, value in values.items():
            first = PLANE_COLUMNS[name]
            table[k, first : first + len(value)] = value
    return device_copy(table, mi.Float)


@dataclass
class PlaneRow:
    """Row ``k`` of a plane table, read a quantity at a time."""

    table: object
    k: int

    def get(self, kind, name: str):
        """Quantity ``name`` (PLANE_COLUMNS) as ``kind``: mi.Float, or a 3-vector type."""
        first = self.k * PLANE_ROW + PLANE_COLUMNS[name]
        if kind is mi.Float:
            return dr.gather(mi.Float, self.table, first)
        return kind(*(dr.gather(mi.Float, self.table, first + c) for c in range(3)))


class RealGeometry:
    """The real world as Mitsuba shapes, the depth mesh and the extended planes (each their
    own Mitsuba scene), and how a ray that meets them is answered (distance, radiance)."""

    def __init__(self, realmap, cam_radiance, settings: GeometrySettings, exposure: float = 1.0):
        """``realmap``: the frame's ``RealWorldMap``; ``cam_radiance``: its pixels' radiance
        (mi.Color3f, env units, one lane per pixel); ``exposure``: camera units per env unit.
        The mesh is a sequence's fused surface where the map has one (``realmap.fused_mesh``),
        else the frame's depth mesh."""
        self.realmap, self.cam_radiance, self.settings = realmap, cam_radiance, settings
        self.mesh_scene, self.fused = None, None
        if settings.mode in ("mesh", "hybrid"):
            fused = realmap.fused_mesh
            if fused is not None:
                self.fused = mitsuba_mesh("fused", fused.vertices, fused.faces, fused.color / np.float32(exposure))
                mesh = self.fused
            else:
                vertices, faces = depth_mesh_arrays(
                    realmap.depth_filled_m,
                    realmap.intr,
                    realmap.cam_to_world,
                    settings.max_edge_ratio,
                    settings.mesh_stride_px,
                )
                # Every edge cut (pixels coarser than the edge rule allows): no mesh to meet.
                mesh = mitsuba_mesh("depth_mesh", vertices, faces) if len(faces) else None
            if mesh is not None:
                self.mesh_scene = mi.load_dict({"type": "scene", "real_mesh": mesh})
        self.planes = []
        if settings.extend_planes:
            step = 4  # every 4th pixel per axis: enough points for RANSAC, a sixteenth of the work
            p = backproject(realmap.depth_filled_m, realmap.intr)[::step, ::step].reshape(-1, 3)
            p = p @ realmap.cam_to_world[:3, :3].T + realmap.cam_to_world[:3, 3]
            radiance = np.array(cam_radiance).T.reshape(realmap.height, realmap.width, 3)
            self.planes = dominant_planes(
                p, radiance[::step, ::step].reshape(-1, 3), realmap.cam_to_world[:3, 3], settings
            )
        self._plane_table = plane_table(self.planes, settings.max_planes) if settings.extend_planes else None

    def trace(self, origin, direction, active):
        """(hit, distance in metres or +inf, radiance towards the origin in env units) of
        world rays: the mesh, then, for the rays it lets through, the planes."""
        hit, t, radiance = self.trace_mesh(origin, direction, active)
        if self._plane_table is not None:
            p_hit, p_t, p_radiance = self.trace_planes(origin, direction, active & ~hit)
            hit, t, radiance = hit | p_hit, dr.select(hit, t, p_t), dr.select(hit, radiance, p_radiance)
        return hit, t, dr.select(hit, radiance, 0.0)

    def trace_mesh(self, origin, direction, active):
        """The mesh's answer (hit, distance in metres or +inf, radiance in env units), hits
        nearer than ``min_distance_m`` skipped (the ray's own surface); no hit without a mesh."""
        hit, t, radiance = mi.Bool(False), mi.Float(dr.inf), mi.Color3f(0.0)
        if self.mesh_scene is not None:
            t0 = self.settings.min_distance_m
            si = self.mesh_scene.ray_intersect(mi.Ray3f(origin + direction * t0, direction), active=active)
            hit = active & si.is_valid()
            pixel, inside, seen = self._pixel(si.p, hit)
            t = dr.select(hit, si.t + t0, dr.inf)
            radiance = dr.gather(
                mi.Color3f, self.cam_radiance, pixel, hit & inside
            )  # the depth mesh is the visible surface
            if self.fused is not None:  # the frame's pixel where it sees the hit, else the fused colour
                fused = self.fused.eval_attribute_3("vertex_color", si, hit & ~seen)
                radiance = dr.select(seen, radiance, mi.Color3f(fused))
        return hit, t, radiance

    def plane_meshes(self, cells: int = PLANE_MESH_CELLS) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each plane as the tracer meets it, for a renderer that traces shapes (the
        same-input peer): its rectangle cut into ``cells`` x ``cells`` squares, less those
        whose centre the frame sees (it projects onto or in front of the visible surface:
        the tracer ignores a plane there), as (vertices V x 3, triangles F x 3) in world
        metres."""

        def local(coords):  # homogeneous rectangle points (u, v, 0, 1), rows along v, u fastest
            v, u = np.meshgrid(coords, coords, indexing="ij")
            return np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)], 1)

        grid = np.linspace(-1.0, 1.0, cells + 1)
        corners, centres = local(grid), local((grid[:-1] + grid[1:]) / 2)
        corner = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
        quads = np.stack([corner[:-1, :-1], corner[:-1, 1:], corner[1:, 1:], corner[1:, :-1]], -1).reshape(-1, 4)
        out = []
        for plane in self.planes:
            frame = plane.to_world()[:3].T
            _, _, seen = self._pixel(mi.Point3f((centres @ frame).T.astype(np.float32)), mi.Bool(True))
            kept = quads[~np.array(seen)]
            faces = np.concatenate([kept[:, [0, 1, 2]], kept[:, [0, 2, 3]]]).astype(np.uint32)
            out.append(((corners @ frame).astype(np.float32), faces))
        return out

    def _pixel(self, p_world, active):
        """(nearest pixel, whether inside the image, whether on or in front of the visible
        surface there) of world points."""
        rm = self.realmap
        p = transform_point(rm.world_to_cam, p_world)
        u, v = rm.intr.project(p.x, p.y, p.z)
        pixel, inside = rm.pixel_index(u, v, active & (p.z > rm.settings.near_m))
        z_far = dr.gather(mi.Float, rm.z_far, pixel, inside)
        return pixel, inside, inside & (p.z <= z_far + rm.settings.thickness_m)

    def trace_planes(self, origin, direction, active):
        """The planes' answer: the nearest hit of a plane that stands for unseen geometry
        (one that does not project onto or in front of the visible surface) and that the
        ray does not leave (an origin within twice the RANSAC distance of it: the fit's own
        points). Each rectangle is intersected analytically, one after the other (a few
        quads: cheaper than a ray-tracing call per plane)."""
        hit, t, radiance = mi.Bool(False), mi.Float(dr.inf), mi.Color3f(0.0)
        for k in range(self.settings.max_planes):
            row = PlaneRow(self._plane_table, k)
            n = row.get(mi.Vector3f, "normal")
            height = dr.dot(n, origin) + row.get(mi.Float, "offset")
            cos_dn = dr.dot(n, direction)
            t_k = -height / dr.select(cos_dn != 0, cos_dn, 1.0)
            p = origin + t_k * direction
            rel = p - row.get(mi.Point3f, "centre")
            u = dr.dot(rel, row.get(mi.Vector3f, "axis_u"))
            v = dr.dot(rel, row.get(mi.Vector3f, "axis_v"))
            own = dr.abs(height) < 2.0 * self.settings.plane_distance_m
            found = active & ~own & (cos_dn != 0) & (t_k > 0) & (t_k < t) & (dr.abs(u) <= 1) & (dr.abs(v) <= 1)
            _, _, seen = self._pixel(p, found)
            accept = found & ~seen
            t = dr.select(accept, t_k, t)
            radiance = dr.select(accept, row.get(mi.Color3f, "radiance"), radiance)
            hit |= accept
        return hit, t, radiance


class RealWorld:
    """How the tracer meets the real world: the screen-space march, the real shapes, or the
    march with the shapes where it misses (``GeometrySettings.mode``)."""

    def __init__(self, realmap, cam_radiance, geometry: RealGeometry | None):
        self.realmap, self.cam_radiance, self.geometry = realmap, cam_radiance, geometry
        self.mode = "screen" if geometry is None else geometry.settings.mode

    def occlusion(self, origin, direction, active, resolve=None):
        """(hit, distance in metres or +inf) of world rays against the real world."""
        return self.trace(origin, direction, active, resolve)[:2]

    def trace(self, origin, direction, active, resolve=None):
        """(hit, distance in metres or +inf, radiance in env units) of world rays (Algorithm 1's
        trace_ss_sray / trace_ss_iray in the "screen" mode); where the march runs and there
        are real shapes (hybrid, or planes), they answer the march's misses among the rays
        of ``resolve`` (default: all; the tracer passes the rays from virtual surfaces)."""
        return self.trace_rays(origin, [(direction, active, resolve)])[0]

    def trace_rays(self, origin, rays: list) -> list:
        """``trace`` of several rays per lane from one origin, ``rays`` a list of (world
        direction, active, resolve): their marches run in one loop."""
        if self.mode == "mesh":
            return [self.geometry.trace(origin, d, active) for d, active, _ in rays]
        marched = self.realmap.march_rays(origin, [(d, active) for d, active, _ in rays])
        out = []
        for (d, active, resolve), (hit, t, pixel) in zip(rays, marched):
            radiance = dr.gather(mi.Color3f, self.cam_radiance, pixel, hit)
            if self.geometry is None:
                out.append((hit, t, radiance))
                continue
            missed = active & ~hit if resolve is None else active & ~hit & resolve
            g_hit, g_t, g_radiance = self.geometry.trace(origin, d, missed)
            out.append((hit | g_hit, dr.select(hit, t, g_t), dr.select(hit, radiance, g_radiance)))
        return out
