"""Procedural 16-layer semantic maps for demos, bags and tests (no Gibson data).

A house is a rectangle split into rooms (binary space partition) with walls and doors; the floor
layer covers the rooms, and each room gets a type (bedroom, living room, kitchen, bathroom, office)
whose objects are axis-aligned rectangular footprints. Small objects (books, cups, ...) stand on
tables. Everything is deterministic by seed and sized in metres, so any grid size and resolution
gives a plausible house. ``exploration`` makes the partial maps an exploring robot would have:
the observed region grows as discs around a path through the rooms.
"""
from dataclasses import dataclass, field

import numpy as np

from msg_adapters import layers_to_labels

from fastmap_ros.model.layers import LAYER_NAMES, NUM_LAYERS, RESOLUTION_M

L = {name: i for i, name in enumerate(LAYER_NAMES)}
# footprint (metres, long side first) of each category's object
SIZES_M = {
    'chair': (0.5, 0.5), 'couch': (2.0, 0.9), 'potted plant': (0.4, 0.4), 'bed': (2.0, 1.5),
    'toilet': (0.7, 0.45), 'tv': (1.1, 0.3), 'dining-table': (1.6, 0.9), 'oven': (0.7, 0.6),
    'sink': (0.6, 0.5), 'refrigerator': (0.8, 0.7), 'book': (0.25, 0.18), 'clock': (0.3, 0.3),
    'vase': (0.2, 0.2), 'cup': (0.1, 0.1), 'bottle': (0.1, 0.1),
}
ROOM_TYPES = {
    'bedroom': ['bed', 'chair', 'tv', 'potted plant', 'clock'],
    'living room': ['couch', 'tv', 'chair', 'chair', 'potted plant', 'dining-table', 'clock'],
    'kitchen': ['refrigerator', 'oven', 'sink', 'dining-table', 'chair', 'chair'],
    'bathroom': ['toilet', 'sink'],
    'office': ['dining-table', 'chair', 'potted plant', 'clock'],
}
TABLE_TOP = ['book', 'vase', 'cup', 'bottle']  # small objects placed on tables
WALL_M, DOOR_M, MIN_ROOM_M = 0.1, 0.9, 2.6


@dataclass
class Room:
    y0: int
    x0: int
    y1: int  # exclusive
    x1: int
    kind: str = ''
    objects: list = field(default_factory=list)  # (layer, y0, x0, y1, x1)

    @property
    def center(self):
        return ((self.y0 + self.y1) // 2, (self.x0 + self.x1) // 2)


def _cells(metres: float, resolution: float) -> int:
    return max(1, int(round(metres / resolution)))


def _split(box, rng, min_cells, wall, rooms, doors, depth=0):
    """Binary space partition of box (y0, x0, y1, x1) into rooms; a door in every split wall."""
    y0, x0, y1, x1 = box
    h, w = y1 - y0, x1 - x0
    can_y, can_x = h >= 2 * min_cells + wall, w >= 2 * min_cells + wall
    stop = depth >= 2 and rng.random() < 0.3
    if not (can_y or can_x) or stop:
        rooms.append(Room(y0, x0, y1, x1))
        return
    horizontal = can_y and (not can_x or h > w or (h == w and rng.random() < 0.5))
    lo_len = h if horizontal else w
    cut = int(rng.integers(min_cells, lo_len - min_cells - wall + 1))
    if horizontal:
        a, b = (y0, x0, y0 + cut, x1), (y0 + cut + wall, x0, y1, x1)
        doors.append(('h', y0 + cut, x0, x1))
    else:
        a, b = (y0, x0, y1, x0 + cut), (y0, x0 + cut + wall, y1, x1)
        doors.append(('v', x0 + cut, y0, y1))
    _split(a, rng, min_cells, wall, rooms, doors, depth + 1)
    _split(b, rng, min_cells, wall, rooms, doors, depth + 1)


def _place(layers, occupied, room, layer, size, rng, margin, tries=30):
    """Put one footprint of `size` cells into room without overlapping; returns the box or None."""
    for _ in range(tries):
        sh, sw = size if rng.random() < 0.5 else size[::-1]
        if sh + 2 * margin > room.y1 - room.y0 or sw + 2 * margin > room.x1 - room.x0:
            continue
        # furniture likes walls: half of the tries hug one
        y = int(rng.integers(room.y0 + margin, room.y1 - margin - sh + 1))
        x = int(rng.integers(room.x0 + margin, room.x1 - margin - sw + 1))
        if rng.random() < 0.5:
            y = room.y0 + margin if rng.random() < 0.5 else room.y1 - margin - sh
        if occupied[y - 1:y + sh + 1, x - 1:x + sw + 1].any():
            continue
        layers[layer, y:y + sh, x:x + sw] = 1
        occupied[y:y + sh, x:x + sw] = True
        return (layer, y, x, y + sh, x + sw)
    return None


def synthetic_house(seed: int = 0, height: int = 224, width: int = 224,
                    resolution: float = RESOLUTION_M):
    """-> (layers uint8 (16, H, W) 0/1, rooms). Floor (layer 0) covers the rooms and lies under the
    objects; walls and outside are cells with no layer."""
    rng = np.random.default_rng(seed)
    layers = np.zeros((NUM_LAYERS, height, width), np.uint8)
    wall = _cells(WALL_M, resolution)
    outer = min(_cells(0.3, resolution), max(0, min(height, width) // 10))
    box = (outer + wall, outer + wall, height - outer - wall, width - outer - wall)
    if box[2] <= box[0] or box[3] <= box[1]:
        return layers, []
    rooms, doors = [], []
    _split(box, rng, _cells(MIN_ROOM_M, resolution), wall, rooms, doors)
    for room in rooms:
        layers[L['floor'], room.y0:room.y1, room.x0:room.x1] = 1
    door = _cells(DOOR_M, resolution)
    for kind, at, lo, hi in doors:  # a door opening somewhere along each split wall
        if hi - lo <= door:
            start = lo
        else:
            start = int(rng.integers(lo, hi - door + 1))
        if kind == 'h':
            layers[L['floor'], at:at + wall, start:start + door] = 1
        else:
            layers[L['floor'], start:start + door, at:at + wall] = 1
    occupied = np.zeros((height, width), bool)
    margin = _cells(0.05, resolution)
    kinds = list(ROOM_TYPES)
    for room in rooms:
        area_m2 = (room.y1 - room.y0) * (room.x1 - room.x0) * resolution ** 2
        room.kind = 'bathroom' if area_m2 < 9 and rng.random() < 0.6 else kinds[int(rng.integers(len(kinds)))]
        for name in ROOM_TYPES[room.kind]:
            if rng.random() < 0.15:
                continue
            size = tuple(_cells(m, resolution) for m in SIZES_M[name])
            box_ = _place(layers, occupied, room, L[name], size, rng, margin)
            if box_ is None:
                continue
            room.objects.append(box_)
            if name == 'dining-table':
                _table_top(layers, box_, rng, resolution, room)
    return layers, rooms


def _table_top(layers, table, rng, resolution, room):
    """A few small objects inside a table's footprint (they win over the table in label grids)."""
    _, y0, x0, y1, x1 = table
    for name in TABLE_TOP:
        if rng.random() < 0.4:
            continue
        sh, sw = (_cells(m, resolution) for m in SIZES_M[name])
        if sh >= y1 - y0 or sw >= x1 - x0:
            continue
        y = int(rng.integers(y0, y1 - sh + 1))
        x = int(rng.integers(x0, x1 - sw + 1))
        layers[L[name], y:y + sh, x:x + sw] = 1
        room.objects.append((L[name], y, x, y + sh, x + sw))


def house_labels(layers: np.ndarray) -> np.ndarray:
    """Label grid int8 (H, W) of a full synthetic house: 0 no layer, 1 + i layer i (no unknowns)."""
    return layers_to_labels(layers, threshold=0.5)


def exploration(rooms, height: int, width: int, steps: int = 6, seed: int = 0,
                resolution: float = RESOLUTION_M, radius_m: float = 2.0) -> list:
    """Observed masks bool (H, W), one per step, growing along a path through the rooms' centres:
    step k has seen discs of radius_m around the first k+1 path stretches."""
    rng = np.random.default_rng(seed + 7919)
    order = list(rng.permutation(len(rooms))) if rooms else []
    points = [rooms[i].center for i in order] or [(height // 2, width // 2)]
    if len(points) == 1:  # one room: walk across it
        points = [points[0], (points[0][0], min(width - 1, points[0][1] + width // 3))]
    # sample the polyline densely, then cut it into `steps` growing prefixes
    path = []
    for (ya, xa), (yb, xb) in zip(points[:-1], points[1:]):
        n = max(2, int(np.hypot(yb - ya, xb - xa)))
        t = np.linspace(0, 1, n, endpoint=False)
        path += list(zip(ya + t * (yb - ya), xa + t * (xb - xa)))
    path.append(points[-1])
    path = np.asarray(path)
    radius = radius_m / resolution
    r = int(np.ceil(radius))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = dy ** 2 + dx ** 2 <= radius ** 2
    masks, seen = [], np.zeros((height, width), bool)
    ends = np.linspace(1, len(path), steps).round().astype(int)
    start = 0
    for end in ends:
        for y, x in path[start:end:max(1, r // 3)].tolist() + [path[end - 1].tolist()]:
            y, x = int(round(y)), int(round(x))
            ya, xa = max(0, y - r), max(0, x - r)
            yb, xb = min(height, y + r + 1), min(width, x + r + 1)
            if ya < yb and xa < xb:
                seen[ya:yb, xa:xb] |= disc[ya - y + r:yb - y + r, xa - x + r:xb - x + r]
        masks.append(seen.copy())
        start = end
    return masks


def partial_labels(labels: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """The label grid as seen: -1 (unknown) where not observed."""
    return np.where(observed, labels, -1).astype(np.int8)


def partial_layer_percent(layers: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Layer grids as seen, int8 (16, H, W): 100 where a layer is, 0 where observed without it,
    -1 unknown."""
    return np.where(observed[None], layers.astype(np.int8) * 100, -1).astype(np.int8)


def explore_sequence(seed: int = 0, height: int = 224, width: int = 224,
                     resolution: float = RESOLUTION_M, steps: int = 6, radius_m: float = 2.0):
    """-> (layers uint8 (16, H, W), labels int8 (H, W), observed masks list of bool (H, W))."""
    layers, rooms = synthetic_house(seed, height, width, resolution)
    masks = exploration(rooms, height, width, steps, seed, resolution, radius_m)
    return layers, house_labels(layers), masks
