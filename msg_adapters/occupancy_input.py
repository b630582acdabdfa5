"""A robot stack's maps as one label grid: the geometry from an occupancy grid (slam_toolbox's or
map_server's /map: 0 free, 100 occupied, -1 unknown), the objects from category grids (a segmenter's
projected detections, 0..100 percent per cell, -1 unknown) for any subset of the layers, each at its
own resolution, origin and size.

A cell's label (msg_adapters.labels): where a category grid says its layer is present (at least
threshold), that object, the rarer object winning a shared cell (layers_to_labels' priority); else
as the occupancy grid reads with map_server's thresholds: occupancy p = value / 100 above
occupied_thresh no layer (a wall, clutter), below free_thresh floor, otherwise (and -1) unknown.
A floor category grid adds floor where the occupancy grid has nothing to say. A layer with no grid is
not observed: it adds nothing.
"""
import math

import numpy as np

from msg_adapters.errors import GeometryError, LabelRangeError, LayerMismatchError, MapFormatError
from msg_adapters.grid import grid_info, grid_values
from msg_adapters.labels import EMPTY, FLOOR_LAYER, layers_to_labels, UNKNOWN
from msg_adapters.layer_grids import percent_to_probs

FLOOR_LABEL = 1 + FLOOR_LAYER
OCCUPIED_VALUES = (0, 100)  # what an occupancy grid holds besides -1 (a label grid holds 1.. too)


def looks_like_occupancy(values) -> bool:
    """True for a grid that holds 100 and otherwise only -1 and 0: an occupancy grid (no label grid
    holds 100), published where labels are expected."""
    values = np.asarray(values)
    if not values.size or values.max() != 100:
        return False
    return bool(np.isin(values, (UNKNOWN,) + OCCUPIED_VALUES).all())


def occupancy_labels(values, free_thresh: float = 0.25, occupied_thresh: float = 0.65):
    """int8 labels (-1 unknown, 0 no layer, 1 floor) of occupancy values (-1..100) as map_server
    reads them: value / 100 > occupied_thresh no layer, < free_thresh floor, else unknown."""
    values = np.asarray(values)
    if values.size and (values.min() < -1 or values.max() > 100):
        raise LabelRangeError(f'occupancy values must be in -1..100, got {values.min()}..{values.max()}')
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise ValueError(f'need 0 <= free_thresh <= occupied_thresh <= 1, got {free_thresh}, {occupied_thresh}')
    p = values.astype(np.float32) / np.float32(100)
    labels = np.full(values.shape, UNKNOWN, np.int8)
    known = values >= 0
    labels[known & (p < free_thresh)] = FLOOR_LABEL
    labels[known & (p > occupied_thresh)] = EMPTY
    return labels


def resample(values, source, target, fill=UNKNOWN):
    """values (source.shape) on the cells of target (GridInfo, the same frame): each target cell takes
    the source cell under its centre (nearest neighbour; the origins' yaws are honoured), fill where
    no source cell lies."""
    if source.same_geometry(target):
        return np.asarray(values)
    rows, cols = np.mgrid[0:target.height, 0:target.width].astype(np.float64)
    a, b = target.yaw, source.yaw
    gx, gy = (cols + 0.5) * target.resolution, (rows + 0.5) * target.resolution
    x = target.origin[0] + math.cos(a) * gx - math.sin(a) * gy - source.origin[0]
    y = target.origin[1] + math.sin(a) * gx + math.cos(a) * gy - source.origin[1]
    sc = np.floor((math.cos(b) * x + math.sin(b) * y) / source.resolution).astype(np.int64)
    sr = np.floor((-math.sin(b) * x + math.cos(b) * y) / source.resolution).astype(np.int64)
    inside = (sr >= 0) & (sr < source.height) & (sc >= 0) & (sc < source.width)
    out = np.full(target.shape, fill, np.asarray(values).dtype)
    out[inside] = np.asarray(values)[sr[inside], sc[inside]]
    return out


def _named(name: str, e: Exception) -> MapFormatError:
    """e with the topic that carried the grid in front (its type kept)."""
    kind = type(e) if isinstance(e, MapFormatError) else MapFormatError
    return kind(f'{name}: {e}' if name else str(e))


def occupancy_to_labels(grid_msg, layer_msgs: dict, num_layers: int = 16, *, free_thresh: float = 0.25,
                        occupied_thresh: float = 0.65, threshold: float = 0.5, max_cells=None,
                        names: dict = None):
    """-> (labels int8 (H, W), GridInfo of grid_msg) of an occupancy grid and category grids.

    layer_msgs: {layer index: its latest category grid (OccupancyGrid of percent)}, any subset;
    names: {'map' or layer index: the topic it came on}, put in front of every error's text, which
    says the field at fault. The labels carry grid_msg's geometry, frame and stamp."""
    names = names or {}
    try:
        info = grid_info(grid_msg, max_cells=max_cells)
        labels = occupancy_labels(grid_values(grid_msg, info), free_thresh, occupied_thresh)
    except MapFormatError as e:
        raise _named(names.get('map', ''), e) from None
    if not layer_msgs:
        return labels, info
    probs = np.zeros((num_layers,) + info.shape, np.float32)
    for index, msg in sorted(layer_msgs.items()):
        name = names.get(index, f'layer {index}')
        try:
            if not 0 <= index < num_layers:
                raise LayerMismatchError(f'layer index {index} outside 0..{num_layers - 1}')
            layer_info = grid_info(msg, max_cells=max_cells)
            if layer_info.frame_id != info.frame_id:
                raise GeometryError(f'header.frame_id {layer_info.frame_id!r} differs from the map\'s '
                                    f'{info.frame_id!r} (no tf: publish the layers in the map frame)')
            values = grid_values(msg, layer_info)
            try:
                layer, _ = percent_to_probs(values)  # unknown cells: 0
            except LabelRangeError as e:
                raise LabelRangeError(f'data: {e}') from None
        except MapFormatError as e:
            raise _named(name, e) from None
        probs[index] = resample(layer, layer_info, info, fill=0.0)
    seen = layers_to_labels(probs, threshold=threshold)  # 0 none, 1 floor, 2.. the winning object
    objects = seen > FLOOR_LABEL
    labels[objects] = seen[objects]
    labels[(seen == FLOOR_LABEL) & (labels == UNKNOWN)] = FLOOR_LABEL
    return labels, info
