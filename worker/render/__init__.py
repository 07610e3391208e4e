"""Ray-cast renderer: depth, person, body-part and back-face layers per camera (Open3D/Embree)."""

from worker.render.colorize import colorize_depth, colorize_parts, colorize_persons
from worker.render.errors import RenderError, RenderShapeError
from worker.render.layers import RenderLayers
from worker.render.mesh import RenderMesh
from worker.render.rays import GridRays, RayCache, grid_rays
from worker.render.roi import region_of_interest
from worker.render.scene import RayLabels, SceneRenderer, render_layers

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
