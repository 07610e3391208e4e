"""Ray-cast renderer: depth, person, body-part and back-face layers per camera (Open3D/Embree)."""

from worker.vision.render.colorize import colorize_depth, colorize_parts, colorize_persons
from worker.vision.render.errors import RenderError, RenderShapeError
from worker.vision.render.layers import RenderLayers
from worker.vision.render.mesh import RenderMesh
from worker.vision.render.rays import GridRays, RayCache, grid_rays
from worker.vision.render.roi import region_of_interest
from worker.vision.render.scene import RayLabels, SceneRenderer, render_layers

__all__ = [
    "GridRays",
    "RayCache",
    "RayLabels",
    "RenderError",
    "RenderLayers",
    "RenderMesh",
    "RenderShapeError",
    "SceneRenderer",
    "colorize_depth",
    "colorize_parts",
    "colorize_persons",
    "grid_rays",
    "region_of_interest",
    "render_layers",
]
