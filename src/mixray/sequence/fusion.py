"""Real-world map of a sequence: TSDF fusion of its RGB-D frames, ray-cast at each frame's pose.

The paper reconstructs the real scene with KinectFusion; a single Kinect depth map has holes
and disparity-quantised noise. Here the frames of a
sequence are integrated into an Open3D tensor ``VoxelBlockGrid`` (CPU) at their world poses,
the zero level set is extracted (marching cubes; vertex normals from the TSDF gradient, vertex
colours the frames' weighted mean) and ray-cast from each frame's camera with Mitsuba: z-depth
and the interpolated normal; the whole mesh goes with the frame's surface, for the
``"mesh"`` and ``"hybrid"`` real geometry (``render.realgeometry``).
Pixels whose ray misses the fused surface (nothing observed there in any frame) keep the
single-frame map (realworld.single_frame_surface), so the map stays hole-free.

Units: metres; poses camera-to-world (OpenCV camera: x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from ..render.camera import face_against, pixel_centre_rays, rotate
from ..render.capture import Capture
from ..render.realworld import FusedMesh, Surface, single_frame_surface


@dataclass
class FusionSettings:
    """TSDF fusion (metres): the voxel size trades normal noise against detail (below two
    voxels it is lost); docs/method/realworld.md gives the figures behind each value."""

    voxel_size_m: float = 0.02
    trunc_voxels: float = 4.0  # truncation band 8 cm: Kinect depth noise at 3 m is ~6 cm
    depth_max_m: float = 4.0  # beyond, disparity noise exceeds the truncation band
    depth_min_m: float = 0.1
    # Voxels observed once count (Open3D's weight is the observation count; the extraction
    # needs weight > threshold).
    weight_threshold: float = 0.5
    block_resolution: int = 8  # voxels per block edge (16 cm blocks)
    block_count: int = 40000  # initial hash-map capacity; it grows when full


def _o3d():
    import open3d as o3d
    import open3d.core as o3c

    return o3d, o3c


def _intrinsic_tensor(intr):
    _, o3c = _o3d()
    k = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]], dtype=np.float64)
    return o3c.Tensor(k)


def _extrinsic_tensor(cam_to_world: np.ndarray):
    _, o3c = _o3d()
    return o3c.Tensor(np.ascontiguousarray(np.linalg.inv(cam_to_world), dtype=np.float64))


class FusedMap:
    """A TSDF volume (world frame) of every frame integrated so far."""

    def __init__(self, settings: FusionSettings | None = None):
        o3d, o3c = _o3d()
        self.settings = s = settings or FusionSettings()
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=s.voxel_size_m,
            block_resolution=s.block_resolution,
            block_count=s.block_count,
            device=o3c.Device("CPU:0"),
        )
        self.frames = 0
        self._scene = None  # Mitsuba scene of the extracted surface, built on first ray-cast
        self.arrays: FusedMesh | None = None  # the same as arrays, with the fused colour
        self.last = None

    def integrate(self, capture: Capture) -> None:
        o3d, o3c = _o3d()
        s = self.settings
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(capture.depth_m, dtype=np.float32)))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(capture.color, dtype=np.float32)))
        k, ext = _intrinsic_tensor(capture.intrinsics), _extrinsic_tensor(capture.cam_to_world)
        blocks = self.grid.compute_unique_block_coordinates(depth, k, ext, 1.0, s.depth_max_m, s.trunc_voxels)
        # The colour is the weighted running mean over the frames (camera units): registered depth and colour.
        self.grid.integrate(blocks, depth, color, k, k, ext, 1.0, s.depth_max_m, s.trunc_voxels)
        self.frames += 1
        self._scene = None

    def mesh(self):
        """The fused surface as a Mitsuba scene: marching cubes over voxels seen at least
        ``weight_threshold`` times, with TSDF-gradient vertex normals (world frame)."""
        if self._scene is None:
            legacy = self.grid.extract_triangle_mesh(weight_threshold=self.settings.weight_threshold).to_legacy()
            vertices = np.asarray(legacy.vertices, dtype=np.float32)
            faces = np.asarray(legacy.triangles, dtype=np.uint32)
            if len(faces) == 0:
                raise ValueError("fusion produced an empty surface")
            self.arrays = FusedMesh(vertices, faces, np.asarray(legacy.vertex_colors, dtype=np.float32))
            mesh = mi.Mesh("fused", len(vertices), len(faces), has_vertex_normals=True)
            params = mi.traverse(mesh)
            params["vertex_positions"] = mi.Float(vertices.ravel())
            params["faces"] = mi.UInt32(faces.ravel())
            params["vertex_normals"] = mi.Float(np.asarray(legacy.vertex_normals, dtype=np.float32).ravel())
            params.update()
            self._scene = mi.load_dict({"type": "scene", "fused": mesh})
        return self._scene

    def raycast(self, capture: Capture) -> tuple[np.ndarray, np.ndarray]:
        """(z-depth H x W in metres, 0 where the ray misses; unit normals H x W x 3 in the
        camera frame, facing the camera) at the capture's pose, through pixel centres.

        Ray-cast on the extracted mesh with Mitsuba (the same ray tracer as the renderer):
        Open3D's own ``VoxelBlockGrid.ray_cast`` can hang in a TBB wait (Open3D 0.20,
        isl-org/Open3D#6821)."""
        s = self.settings
        h, w = capture.shape
        origin, direction, dir_cam_z = pixel_centre_rays(capture.intrinsics, capture.cam_to_world, w, h)
        si = self.mesh().ray_intersect(mi.Ray3f(origin, direction))
        z = si.t * dir_cam_z
        hit = si.is_valid() & (z > s.depth_min_m) & (z < s.depth_max_m)
        n_world = face_against(si.sh_frame.n, direction)
        n_cam = rotate(np.linalg.inv(capture.cam_to_world), n_world)
        depth = np.where(np.array(hit), np.array(z), 0.0).reshape(h, w).astype(np.float32)
        normal = np.where(depth[..., None] > 0, np.array(n_cam).T.reshape(h, w, 3), 0.0)  # Dr.Jit: 3 x N
        return depth, normal.astype(np.float32)

    def surface(self, capture: Capture) -> tuple[Surface, dict]:
        """The frame's hole-free surface and what fusion changed (see ``fusion_stats``)."""
        fused_depth, fused_normal = self.raycast(capture)
        single = single_frame_surface(capture.depth_m, capture.intrinsics)
        hit = fused_depth > 0
        surface = Surface(
            np.where(hit, fused_depth, single.depth_m).astype(np.float32),
            np.where(hit[..., None], fused_normal, single.normal_cam).astype(np.float32),
            self.arrays,
        )
        stats = fusion_stats(capture.depth_m, hit, single, surface)
        self.last = (capture, single, surface, hit, stats)  # for plot_fusion
        return surface, stats


def normal_noise_deg(normal_cam: np.ndarray, depth_m: np.ndarray, radius: int = 3) -> float:
    """Median angle (degrees) between each normal and the mean normal of its
    (2 radius + 1)^2 window, over windows without a depth edge (depth range < 2 % of z):
    how rough the map's normals are on smooth surfaces."""
    from scipy import ndimage

    size = 2 * radius + 1
    mean = np.stack([ndimage.uniform_filter(normal_cam[..., c], size) for c in range(3)], axis=-1)
    mean /= np.maximum(np.linalg.norm(mean, axis=-1, keepdims=True), 1e-12)
    smooth = (ndimage.maximum_filter(depth_m, size) - ndimage.minimum_filter(depth_m, size)) < 0.02 * depth_m
    cos = np.clip(np.sum(mean * normal_cam, axis=-1), -1, 1)
    return float(np.degrees(np.median(np.arccos(cos[smooth])))) if smooth.any() else float("nan")


def fusion_stats(raw_depth_m: np.ndarray, fused_hit: np.ndarray, single: Surface, fused: Surface) -> dict:
    """Holes (fraction of pixels) and normal noise (degrees), single-frame vs fused."""
    raw_hole = raw_depth_m <= 0
    return {
        "raw_hole_fraction": float(raw_hole.mean()),
        "fused_miss_fraction": float((~fused_hit).mean()),
        "raw_holes_filled_by_fusion": float((raw_hole & fused_hit).sum() / max(raw_hole.sum(), 1)),
        "normal_noise_deg_single_frame": normal_noise_deg(single.normal_cam, single.depth_m),
        "normal_noise_deg_fused": normal_noise_deg(fused.normal_cam, fused.depth_m),
        "final_hole_fraction": float((fused.depth_m <= 0).mean()),
    }


def plot_fusion(
    capture: Capture, single: Surface, fused: Surface, fused_hit: np.ndarray, stats: dict, path: str
) -> None:
    """PNG: the raw depth's holes, the single-frame and the fused normals (camera frame,
    RGB = 0.5 + 0.5 n) and where the fused surface is used; ``stats`` from fusion_stats."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(20, 4.2))
    panels = [
        (capture.depth_m <= 0, f"raw depth holes ({stats['raw_hole_fraction']:.1%})", "gray"),
        (
            0.5 + 0.5 * single.normal_cam,
            f"single-frame normals (noise {stats['normal_noise_deg_single_frame']:.1f} deg)",
            None,
        ),
        (0.5 + 0.5 * fused.normal_cam, f"fused normals (noise {stats['normal_noise_deg_fused']:.1f} deg)", None),
        (
            fused_hit,
            f"fused surface used ({1 - stats['fused_miss_fraction']:.1%}; "
            f"{stats['raw_holes_filled_by_fusion']:.0%} of holes)",
            "gray",
        ),
    ]
    for a, (img, title, cmap) in zip(ax, panels):
        a.imshow(np.clip(img, 0, 1) if cmap is None else img, cmap=cmap)
        a.set_title(title)
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=60, format="png")
    plt.close(fig)
