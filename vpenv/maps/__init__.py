"""Viewpoint maps (paper Sec. IV): data collection, smoothing, query, save/load, plots.

* :class:`MapRecords` (``data``): per-detection viewpoint angles, scores and labels, plus
  exposure records; ``.npz`` without pickle.
* :func:`build.build_records` (``build``): renders training objects from hemisphere views and
  collects the records (parallel, resumable).
* :class:`ViewpointMaps` / :class:`MapParams` (``maps``): the five smoothed maps, bilinear
  periodic :meth:`ViewpointMaps.query`, :meth:`ViewpointMaps.best_view`, save/load.
* :func:`load_default_maps` (``defaults``): the maps shipped in ``vpenv/assets``.
* :func:`plot.plot_maps`: the paper's Fig. 4.
"""

from vpenv.maps.data import MapRecords
from vpenv.maps.defaults import default_map_path, load_default_maps
from vpenv.maps.maps import MAP_NAMES, MapParams, ViewpointMaps, angle_grid, smooth

__all__ = [
    "MAP_NAMES",
    "MapParams",
    "MapRecords",
    "ViewpointMaps",
    "angle_grid",
    "default_map_path",
    "load_default_maps",
    "smooth",
]
