"""Meshing settings: per-pair meshes, TSDF fusion in cells, LOD tiles, texturing, export, orthomosaic and bathymetry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class MeshConfig:
    """The `mesh.*` settings. Each meshing stage reads some of them, and only those enter its fingerprint and its
    items' keys (pipeline/stages_mesh.py, STAGE_SETTINGS): a setting of one group leaves the products of the stages
    that do not read it as they are."""

    # --- per-pair meshes (meshing/pair_mesh.py) ---
    pair_max_edge_m: float = 0.25
    """Triangles of a pair mesh with any edge longer than this are dropped (bridges over gaps and occlusions)."""
    pair_max_view_angle_deg: float = 80.0
    """Triangles whose normal is further than this from the view ray are dropped (steep, badly observed faces)."""
    pair_outlier_sigma: float = 3.0
    """A point whose depth differs from the mean of its Delaunay neighbours by more than this many robust sigmas
    (and by more than pair_outlier_min_m) is dropped as a mismatch; 0 disables."""
    pair_outlier_min_m: float = 0.01
    """Depth residuals below this are never outliers."""
    pair_smooth_iterations: int = 1
    """Laplacian smoothing of the depths (along each point's ray) over the Delaunay neighbours, n passes; averages
    stereo noise down before fusion at the cost of blurring relief over a few point spacings."""
    pair_min_points: int = 10
    """A pair with fewer stereo points than this gets no mesh."""
    dense: bool = False
    """Add dense points from OpenCV SGBM on the rectified pair (needs the right image)."""
    dense_image_scale: float = 0.5
    """SGBM runs on images resized by this factor (1360x1024 -> 680x512 at 0.5)."""
    dense_num_disparities: int = 128
    """SGBM disparity search range at the SGBM scale (multiple of 16)."""
    dense_block_size: int = 5
    """SGBM block size (odd)."""
    dense_step_px: int = 4
    """Keep every n-th dense pixel in each direction (at the SGBM scale) before meshing."""
    dense_max_depth_m: float = 10.0
    """Dense points further than this from the camera are dropped."""

    # --- fusion (meshing/tsdf.py, meshing/cells.py) ---
    voxel_size_m: float = 0.01
    """TSDF voxel edge length."""
    sdf_trunc_m: float = 0.04
    """TSDF truncation distance; about 4 voxels."""
    block_resolution: int = 16
    """Voxels per block edge of Open3D's VoxelBlockGrid."""
    fuse_image_scale: float = 0.25
    """Depth images rendered from the placed pair meshes at this fraction of the full image size."""
    depth_max_m: float = 10.0
    """Depth beyond this is not integrated."""
    weight_threshold: float = 0.5
    """Voxels with less integration weight than this are not meshed (Open3D keeps weight > threshold, so 0.5
    keeps surfaces seen by a single pair; 1.5 needs two)."""
    cell_size_m: float = 5.0
    """Fusion cells are squares of this size in x/y (north/east) aligned to the world origin."""
    cell_margin_m: float = 0.5
    """Each cell is fused over its square grown by this margin, then cropped to the square (seamless stitching)."""
    device: str = "CPU:0"
    """Open3D device for fusion ("CPU:0" or "CUDA:0")."""

    # --- levels of detail (meshing/lod.py) ---
    lod_face_fractions: tuple[float, ...] = (1.0, 0.2, 0.04)
    """Face count of each level as a fraction of the full cell mesh, finest first."""
    lod_min_faces: int = 200
    """No level is simplified below this many faces."""
    lod_simplifier: str = "fqmr"
    """Quadric edge collapse by "fqmr" (pyfqmr, Fast Quadric Mesh Simplification: much faster, borders kept
    exactly, vertex colours from the nearest vertex of the finer mesh) or "meshlab" (pymeshlab, with normal
    preservation and planar quadrics; colours carried through the collapses). Texture makes level 1 with it too."""

    # --- texturing (meshing/texture.py, meshing/blend.py) ---
    texture_texel_m: float = 0.004
    """Texture atlas texel size on the surface."""
    texture_max_atlas_px: int = 4096
    """Largest atlas edge per cell; the texel size is coarsened to fit."""
    texture_parametrization: Literal["auto", "planar", "charts", "xatlas"] = "auto"
    """Atlas charts: "planar" (top-down, one chart per cell), "charts" (axis-projected charts, shelf-packed: walls and
    overhangs in bounded time), "xatlas" (xatlas's chart search: unbounded time on steep cells, with the GIL held),
    or "auto" (planar unless steep, then charts)."""
    texture_steep_area_max: float = 0.05
    """auto: "charts" is used when more than this fraction of a cell's area is steeper than 70 deg."""
    texture_image_scale: float = 1.0
    """Images are resampled at this fraction of full size for texturing and the orthomosaic (1: full resolution;
    0.5 is faster and, on 1360x1024 images, still finer than the 4 mm texels)."""
    view_nadir_weight: float = 1.0
    """Exponent of the cosine between face normal and view ray in the view score."""
    view_centre_weight: float = 1.0
    """Weight of the distance from the image centre (normalised radius) in the view score."""
    view_focus_weight: float = 1.0
    """Exponent of the relative image sharpness (variance of the Laplacian) in the view score."""
    view_max_candidates: int = 24
    """At most this many views texture a cell: those covering most of it (each point by two), then the nearest."""
    view_label_step: int = 2
    """The best view is chosen on every this-many-th texel / ground pixel in each direction and spread over the
    block (1: at every one); colours are still sampled at every texel."""
    blend_levels: int = 5
    """Laplacian pyramid levels of the multi-band blending; 1 disables blending (hard seams)."""

    # --- export (core/formats/mesh_files.py) ---
    crs_epsg: int | None = None
    """Projected CRS of the exports and maps; None = the UTM zone of the dive origin."""

    # --- orthomosaic and bathymetry (meshing/ortho.py) ---
    ortho_resolution_m: float = 0.005
    """Ground sample distance of the orthomosaic."""
    bathymetry_resolution_m: float = 0.05
    """Cell size of the bathymetry raster."""
    ortho_tile_px: int = 1024
    """The orthomosaic is computed and blended in square tiles of this many pixels (bounded memory)."""
    ortho_source: str = "atlas"
    """"atlas": each ground pixel is dropped onto its cell's textured (LOD 1) mesh and takes the blended atlas colour
    there, which the texture stage already chose from the best views; "views": every tile chooses and blends the
    views again on the fused surface (the same method, at several times the cost; docs/meshing.md)."""
