"""Grid geometry, part of the wire contract: the grid layout, oriented boxes and polygons.

Every grid on the bus (fused grid, uncertainty map, truth grid) uses this one layout, so the
simulator, the fusion core and the evaluation all map world metres to cells through here.
"""

from .boxes import box_cells, box_corners, rasterize_boxes
from .grid import GridSpec
from .polygons import rasterize_polygons, to_pixels

__all__ = ["GridSpec", "box_cells", "box_corners", "rasterize_boxes", "rasterize_polygons", "to_pixels"]
