"""Procedural homes that look like Gibson semantic maps, and a robot's exploration of them.

``synthetic_home`` draws a home: a footprint split into rooms (binary space partition), walls as
unlabelled gaps between the rooms' floors, one doorway in every split wall (so every room is reached
through doorways), room types by size (living room, kitchen, bedrooms, bathroom) and furniture of
each type placed against the walls (a bed's head, a kitchen counter of refrigerator, oven and sink, a
couch facing a tv), a dining table with chairs, small objects on tables and shelves. As in the
Gibson maps, objects never overlap the floor layer (a thin unlabelled gap surrounds each), and the
floor is speckled with single-cell holes and ragged along the walls.

``explore_home`` gives the partial maps a robot with a ~2.5 m range sensor would have after driving
along a path through the doorways: at poses along the path, rays are cast through free space, so
walls block sight. It works on any 16-layer map (a generated home, or a Gibson floor, whose free
space is guessed from its layers). Numpy and scipy only; deterministic by seed.
"""
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from fastmap_ros.model.layers import LAYER_NAMES, NUM_LAYERS, RESOLUTION_M

L = {name: i for i, name in enumerate(LAYER_NAMES)}
WALL_M, DOOR_M, MIN_ROOM_M, MAX_ROOM_M = 0.15, 0.9, 2.9, 7.5
GAP_CELLS = 2  # unlabelled cells around every object (as in Gibson, objects never touch the floor)
SPECKLE = 0.06  # share of floor cells that are single-cell holes
# footprints in metres: (along the wall, depth from the wall)
SIZES_M = {
    'chair': (0.6, 0.6), 'couch': (2.3, 1.0), 'potted plant': (0.5, 0.5), 'bed': (1.8, 2.1),
    'toilet': (0.5, 0.75), 'tv': (1.4, 0.4), 'dining-table': (1.7, 1.0), 'oven': (0.75, 0.65),
    'sink': (0.7, 0.55), 'refrigerator': (0.85, 0.8), 'book': (0.35, 0.25), 'clock': (0.4, 0.2),
    'vase': (0.35, 0.35), 'cup': (0.2, 0.2), 'bottle': (0.2, 0.2),
}
ROOM_KINDS = ('living room', 'kitchen', 'bedroom', 'bathroom')


@dataclass
class HomeRoom:
    """One room: interior cells box (y0, x0, y1, x1; ends exclusive), its doorways (cell boxes
    through the wall), the rooms they lead to, and its objects (layer, y0, x0, y1, x1)."""
    box: tuple
    kind: str = ''
    doors: list = field(default_factory=list)
    neighbours: list = field(default_factory=list)
    objects: list = field(default_factory=list)

    @property
    def center(self):
        y0, x0, y1, x1 = self.box
        return ((y0 + y1) // 2, (x0 + x1) // 2)

    @property
    def area(self):
        y0, x0, y1, x1 = self.box
        return (y1 - y0) * (x1 - x0)


def _cells(metres: float, resolution: float) -> int:
    return max(1, int(round(metres / resolution)))


def _bsp(box, rng, lo, hi, wall, boxes, splits):
    """Binary space partition of box into room boxes at least lo cells wide; boxes longer than hi
    are always split. splits: (horizontal, wall start, along from, along to)."""
    y0, x0, y1, x1 = box
    h, w = y1 - y0, x1 - x0
    can_y, can_x = h >= 2 * lo + wall, w >= 2 * lo + wall
    if not (can_y or can_x) or (max(h, w) <= hi and rng.random() < 0.6):
        boxes.append(box)
        return
    horizontal = can_y and (not can_x or h > 1.15 * w or (w <= 1.15 * h and rng.random() < 0.5))
    n = h if horizontal else w
    cut_lo, cut_hi = max(lo, int(0.3 * n)), min(n - lo - wall, int(0.7 * n))
    cut = int(rng.integers(min(cut_lo, cut_hi), max(cut_lo, cut_hi) + 1))
    if horizontal:
        a, b = (y0, x0, y0 + cut, x1), (y0 + cut + wall, x0, y1, x1)
        splits.append((True, y0 + cut, x0, x1))
    else:
        a, b = (y0, x0, y1, x0 + cut), (y0, x0 + cut + wall, y1, x1)
        splits.append((False, x0 + cut, y0, y1))
    _bsp(a, rng, lo, hi, wall, boxes, splits)
    _bsp(b, rng, lo, hi, wall, boxes, splits)


def _room_ids(rooms, shape) -> np.ndarray:
    ids = np.full(shape, -1, np.int32)
    for k, room in enumerate(rooms):
        y0, x0, y1, x1 = room.box
        ids[y0:y1, x0:x1] = k
    return ids


def _doorways(rooms, splits, shape, rng, wall, door, margin):
    """One doorway through every split wall, between two rooms that face each other there."""
    ids = _room_ids(rooms, shape)
    for horizontal, at, lo, hi in splits:
        side_a = ids[at - 1, lo:hi] if horizontal else ids[lo:hi, at - 1]
        side_b = ids[at + wall, lo:hi] if horizontal else ids[lo:hi, at + wall]
        starts = []
        for s in range(margin, hi - lo - door - margin + 1):
            a, b = side_a[s - margin:s + door + margin], side_b[s - margin:s + door + margin]
            if a[0] >= 0 and b[0] >= 0 and (a == a[0]).all() and (b == b[0]).all():
                starts.append(s)
        if not starts:
            continue
        s = lo + starts[int(rng.integers(len(starts)))]
        ra, rb = int(ids[at - 1, s] if horizontal else ids[s, at - 1]), \
            int(ids[at + wall, s] if horizontal else ids[s, at + wall])
        box = (at, s, at + wall, s + door) if horizontal else (s, at, s + door, at + wall)
        for k, other in ((ra, rb), (rb, ra)):
            rooms[k].doors.append(box)
            rooms[k].neighbours.append(other)


def _connected(rooms, dropped) -> bool:
    keep = [k for k in range(len(rooms)) if k != dropped]
    seen, todo = {keep[0]}, [keep[0]]
    while todo:
        for other in rooms[todo.pop()].neighbours:
            if other != dropped and other not in seen:
                seen.add(other)
                todo.append(other)
    return len(seen) == len(keep)


def _drop_room(rooms, k):
    """Remove room k (the footprint loses a corner) and the doorways that led into it."""
    gone = rooms.pop(k)
    for room in rooms:
        pairs = [(d, n) for d, n in zip(room.doors, room.neighbours) if n != k]
        room.doors = [d for d, _ in pairs if d not in gone.doors]
        room.neighbours = [n - (n > k) for d, n in pairs if d not in gone.doors]


def _assign_kinds(rooms, rng):
    """Largest: living room; smallest: bathroom; the 2nd and 3rd largest a kitchen and a bedroom;
    the rest bedrooms, a second bathroom from six rooms on."""
    order = sorted(range(len(rooms)), key=lambda k: -rooms[k].area)
    n = len(rooms)
    middle = (list(rng.permutation(['kitchen', 'bedroom'])) + ['bedroom'] * n)[:max(0, n - 2)]
    if n >= 6:
        middle[-1] = 'bathroom'
    kinds = (['living room'] + middle + ['bathroom']) if n >= 3 else ['living room', 'kitchen'][:n]
    for k, kind in zip(order, kinds):
        rooms[k].kind = str(kind)


class _Furnisher:
    """Places footprints in one room without overlaps, keeping doorways clear."""

    def __init__(self, layers, blocked, room, rng, resolution):
        self.layers, self.blocked, self.room, self.rng = layers, blocked, room, rng
        self.res = resolution
        self.gap = _cells(0.05, resolution)  # from the wall
        self.clear = _cells(0.12, resolution)  # between objects

    def size(self, name, perp=False):
        along, depth = (_cells(m, self.res) for m in SIZES_M[name])
        return (depth, along) if perp else (along, depth)

    def wall_box(self, side, t, along, depth):
        y0, x0, y1, x1 = self.room.box
        g = self.gap
        return {'n': (y0 + g, x0 + t, y0 + g + depth, x0 + t + along),
                's': (y1 - g - depth, x0 + t, y1 - g, x0 + t + along),
                'w': (y0 + t, x0 + g, y0 + t + along, x0 + g + depth),
                'e': (y0 + t, x1 - g - depth, y0 + t + along, x1 - g)}[side]

    def wall_length(self, side):
        y0, x0, y1, x1 = self.room.box
        return (x1 - x0 if side in 'ns' else y1 - y0) - 2 * self.gap

    def fits(self, box, clear=None):
        y0, x0, y1, x1 = box
        ry0, rx0, ry1, rx1 = self.room.box
        if y0 < ry0 or x0 < rx0 or y1 > ry1 or x1 > rx1 or y1 <= y0 or x1 <= x0:
            return False
        c = self.clear if clear is None else clear
        return not self.blocked[max(0, y0 - c):y1 + c, max(0, x0 - c):x1 + c].any()

    def put(self, name, box, block=True):
        y0, x0, y1, x1 = box
        self.layers[L[name], y0:y1, x0:x1] = True
        if block:
            self.blocked[y0:y1, x0:x1] = True
        self.room.objects.append((L[name], y0, x0, y1, x1))
        return box

    def sides(self, sides=None):
        sides = list(sides or 'nsew')
        return [sides[i] for i in self.rng.permutation(len(sides))]

    def against_wall(self, name, where='any', perp=False, sides=None, tries=12):
        """name's footprint against a wall: 'corner', 'middle' or anywhere along it; -> (box, side)."""
        for side in self.sides(sides):
            along, depth = self.size(name, perp=perp)
            n = self.wall_length(side) - along
            if n < 0:
                continue
            for _ in range(tries):
                if where == 'corner':
                    t = 0 if self.rng.random() < 0.5 else n
                elif where == 'middle':
                    t = int(np.clip(n // 2 + self.rng.integers(-n // 6 - 1, n // 6 + 2), 0, n))
                else:
                    t = int(self.rng.integers(0, n + 1))
                box = self.wall_box(side, t, along, depth)
                if self.fits(box):
                    return self.put(name, box), side
        return None, None

    def row(self, names, sides=None):
        """names side by side along one wall from a corner (a kitchen counter, a bookshelf)."""
        for side in self.sides(sides):
            n = self.wall_length(side)
            t, placed = (0, []) if self.rng.random() < 0.5 else (None, [])
            sizes = [self.size(name) for name in names]
            if t is None:  # from the other corner
                t = max(0, n - sum(a for a, _ in sizes) - self.clear * (len(names) + 1))
            for name, (along, depth) in zip(names, sizes):
                while t + along <= n and not self.fits(self.wall_box(side, t, along, depth)):
                    t += 2
                if t + along > n:
                    break
                placed.append(self.put(name, self.wall_box(side, t, along, depth)))
                t += along + self.clear
            if placed:
                return placed
        return []

    def table_with_chairs(self, tries=40):
        """A dining table away from the walls with chairs around it, cups and bottles on it."""
        y0, x0, y1, x1 = self.room.box
        along, depth = self.size('dining-table')
        chair, off = self.size('chair')[0], _cells(0.1, self.res)
        for _ in range(tries):
            th, tw = (depth, along) if (x1 - x0) >= (y1 - y0) else (along, depth)
            cy = int(self.rng.integers(y0 + chair + off + 2, max(y0 + chair + off + 3, y1 - th - chair - off - 1)))
            cx = int(self.rng.integers(x0 + chair + off + 2, max(x0 + chair + off + 3, x1 - tw - chair - off - 1)))
            table = (cy, cx, cy + th, cx + tw)
            chairs = []
            long_y = th > tw  # the table's long side runs along y
            n_long = 2 if max(th, tw) >= 2.6 * chair else 1
            for k in range(n_long):
                c = (k + 1) * max(th, tw) // (n_long + 1) - chair // 2
                if long_y:
                    chairs += [(cy + c, cx - off - chair, cy + c + chair, cx - off),
                               (cy + c, cx + tw + off, cy + c + chair, cx + tw + off + chair)]
                else:
                    chairs += [(cy - off - chair, cx + c, cy - off, cx + c + chair),
                               (cy + th + off, cx + c, cy + th + off + chair, cx + c + chair)]
            chairs = [b for b in chairs if self.rng.random() < 0.85]
            if self.fits(table, clear=chair + off + self.clear) and all(self.fits(b, 1) for b in chairs):
                self.put('dining-table', table)
                for b in chairs:
                    self.put('chair', b)
                self.on_top(table, ['cup', 'bottle', 'cup', 'vase'])
                return table
        return None

    def on_top(self, box, names):
        """Small objects inside box (on a table); they overlap it, as objects on tables do."""
        y0, x0, y1, x1 = box
        for name in names:
            if self.rng.random() < 0.35:
                continue
            sh, sw = self.size(name)
            if y1 - y0 <= sh + 2 or x1 - x0 <= sw + 2:
                continue
            y = int(self.rng.integers(y0 + 1, y1 - sh))
            x = int(self.rng.integers(x0 + 1, x1 - sw))
            self.put(name, (y, x, y + sh, x + sw), block=False)


def _furnish(f: _Furnisher, kind: str):
    rng = f.rng
    if kind == 'living room':
        couch, side = f.against_wall('couch', 'middle')
        if couch is not None:
            opposite = {'n': 's', 's': 'n', 'w': 'e', 'e': 'w'}[side]
            f.against_wall('tv', 'middle', sides=opposite)
            f.against_wall('chair', sides=[s for s in 'nsew' if s not in (side, opposite)])
        f.against_wall('chair')
        f.against_wall('potted plant', 'corner')
        if rng.random() < 0.6:
            f.against_wall('potted plant', 'corner')
        f.row(['book'] * int(rng.integers(2, 5)))
        if rng.random() < 0.5:
            f.against_wall('clock')
    elif kind == 'bedroom':
        bed, side = f.against_wall('bed', 'middle', perp=True)
        if bed is not None:  # a vase on a night stand beside the bed's head
            f.against_wall('vase', 'any', sides=side)
        f.against_wall('clock')
        if rng.random() < 0.5:
            f.against_wall('chair')
        if rng.random() < 0.4:
            f.against_wall('potted plant', 'corner')
        if rng.random() < 0.4:
            f.row(['book'] * 2)
    elif kind == 'kitchen':
        names = ['refrigerator', 'oven', 'sink']
        f.row(names if rng.random() < 0.5 else names[::-1])
        if f.table_with_chairs() is None:
            f.against_wall('cup')
            f.against_wall('bottle')
        if rng.random() < 0.4:
            f.against_wall('potted plant', 'corner')
    elif kind == 'bathroom':
        f.against_wall('toilet', 'corner', perp=True)
        sink, side = f.against_wall('sink')
        if sink is not None and rng.random() < 0.6:
            f.against_wall('bottle', sides=side)


def _floor(interior, objects, rng, resolution):
    """Floor: interior cells not within GAP_CELLS of an object, ragged along the walls, speckled."""
    near_object = ndimage.binary_dilation(objects, iterations=GAP_CELLS)
    to_wall = ndimage.distance_transform_cdt(interior, metric='taxicab')
    noise = ndimage.gaussian_filter(rng.standard_normal(interior.shape), sigma=max(1.0, 0.25 / resolution))
    noise /= noise.std() + 1e-9
    ragged = 2 + np.clip(np.round(noise * 1.5), 0, 3)  # 2..5 cells from the wall stay bare
    floor = interior & ~near_object & (to_wall > ragged)
    return floor & (rng.random(interior.shape) >= SPECKLE)


def synthetic_home(seed: int = 0, height: int = 224, width: int = 288, resolution: float = RESOLUTION_M):
    """-> (layers bool (16, H, W), rooms [HomeRoom]). Row 0 is the map's origin side. Layer 0 is the
    floor of the rooms and doorways, never under an object; walls and outside have no layer."""
    rng = np.random.default_rng(seed)
    layers = np.zeros((NUM_LAYERS, height, width), bool)
    wall, door = _cells(WALL_M, resolution), _cells(DOOR_M, resolution)
    outer = min(_cells(0.3, resolution), max(0, min(height, width) // 10))
    box = (outer + wall, outer + wall, height - outer - wall, width - outer - wall)
    lo = min(_cells(MIN_ROOM_M, resolution), max(1, (min(box[2] - box[0], box[3] - box[1]) - wall) // 2))
    if box[2] - box[0] < lo or box[3] - box[1] < lo:
        return layers, []
    boxes, splits = [], []
    _bsp(box, rng, lo, _cells(MAX_ROOM_M, resolution), wall, boxes, splits)
    rooms = [HomeRoom(b) for b in boxes]
    _doorways(rooms, splits, (height, width), rng, wall, door, _cells(0.15, resolution))
    if len(rooms) >= 5 and rng.random() < 0.6:  # not always a rectangle: give up a corner room
        y0, x0, y1, x1 = box
        corners = [k for k, r in enumerate(rooms)
                   if (r.box[0] == y0 or r.box[2] == y1) and (r.box[1] == x0 or r.box[3] == x1)]
        corners = [k for k in corners if _connected(rooms, k)]
        if corners:
            _drop_room(rooms, corners[int(rng.integers(len(corners)))])
    _assign_kinds(rooms, rng)
    interior = free_space_of_rooms(rooms, (height, width))
    blocked = np.zeros((height, width), bool)
    keep_clear = _cells(0.8, resolution)
    for room in rooms:  # no furniture in front of a doorway
        for y0, x0, y1, x1 in room.doors:
            blocked[max(0, y0 - keep_clear):y1 + keep_clear, max(0, x0 - keep_clear):x1 + keep_clear] = True
    for room in rooms:
        _furnish(_Furnisher(layers, blocked, room, rng, resolution), room.kind)
    objects = layers[1:].any(0)
    layers[0] = _floor(interior, objects, rng, resolution)
    return layers, rooms


def free_space_of_rooms(rooms, shape) -> np.ndarray:
    """bool (H, W): the rooms' interiors and doorways (where sight passes; walls block it)."""
    free = np.zeros(shape, bool)
    for room in rooms:
        y0, x0, y1, x1 = room.box
        free[y0:y1, x0:x1] = True
        for y0, x0, y1, x1 in room.doors:
            free[y0:y1, x0:x1] = True
    return free


def free_space_of_layers(layers) -> np.ndarray:
    """bool (H, W) free space of a map with no room list (a Gibson floor): every labelled cell,
    with the speckle holes and the gaps around objects (up to 2 cells) closed."""
    known = layers.any(0)
    return known | ndimage.binary_closing(known, structure=np.ones((3, 3), bool), iterations=1)


def _grid_graph(mask):
    """8-connected graph of the True cells of mask (edge weight = step length); -> (graph, index)."""
    h, w = mask.shape
    index = np.full(mask.shape, -1, np.int64)
    index[mask] = np.arange(int(mask.sum()))
    rows, cols, weights = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = index[max(0, -dy):h - max(0, dy), max(0, -dx):w - max(0, dx)]
        b = index[max(0, dy):h - max(0, -dy) or None, max(0, dx):w - max(0, -dx) or None]
        both = (a >= 0) & (b >= 0)
        rows.append(a[both])
        cols.append(b[both])
        weights.append(np.full(int(both.sum()), np.hypot(dy, dx)))
    n = int(mask.sum())
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), (n, n))
    return graph.tocsr(), index


def _route(graph, index, cells, points):
    """Shortest 8-connected path through points (y, x) in order; -> (N, 2) int cells."""
    path = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        _, pred = dijkstra(graph, directed=False, indices=int(index[a]), return_predecessors=True)
        node, leg = int(index[b]), []
        while node >= 0 and node != index[a]:
            leg.append(tuple(cells[node]))
            node = int(pred[node])
        if node >= 0:
            path += leg[::-1]
    return np.asarray(path, np.int64)


def visible(free, y, x, radius) -> np.ndarray:
    """bool (H, W): the cells seen from (y, x) within radius cells; rays stop at the first cell that
    is not free (that cell, a wall, is seen)."""
    h, w = free.shape
    seen = np.zeros(free.shape, bool)
    angles = np.linspace(0, 2 * np.pi, max(64, int(4 * np.pi * radius)), endpoint=False)
    d = np.arange(0, radius + 0.5, 0.5)
    ys = np.rint(y + np.sin(angles)[:, None] * d).astype(np.int64)
    xs = np.rint(x + np.cos(angles)[:, None] * d).astype(np.int64)
    inside = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
    blocked = ~inside | ~free[ys.clip(0, h - 1), xs.clip(0, w - 1)]
    first = np.where(blocked.any(1), blocked.argmax(1), len(d) - 1)
    keep = (np.arange(len(d))[None] <= first[:, None]) & inside
    seen[ys[keep], xs[keep]] = True
    return seen


def _waypoints_of_rooms(rooms, nav, rng):
    """Room centres (moved to the nearest navigable cell) in depth-first order over the doorways
    from a random room."""
    order, todo, seen = [], [int(rng.integers(len(rooms)))], set()
    while todo:
        k = todo.pop()
        if k in seen:
            continue
        seen.add(k)
        order.append(k)
        todo += [n for n in rooms[k].neighbours[::-1] if n not in seen]
    cells = np.argwhere(nav)
    points = []
    for k in order:
        y0, x0, y1, x1 = rooms[k].box
        inside = cells[(cells[:, 0] >= y0) & (cells[:, 0] < y1) & (cells[:, 1] >= x0) & (cells[:, 1] < x1)]
        if len(inside):
            c = np.asarray(rooms[k].center)
            points.append(tuple(inside[np.argmin(((inside - c) ** 2).sum(1))]))
    return points


def _waypoints_spread(nav, rng, count=8):
    """count navigable cells spread over nav (farthest-point sampling from a random one), visited
    nearest first."""
    cells = np.argwhere(nav)
    points = [cells[int(rng.integers(len(cells)))]]
    dist = ((cells - points[0]) ** 2).sum(1)
    for _ in range(count - 1):
        points.append(cells[int(dist.argmax())])
        dist = np.minimum(dist, ((cells - points[-1]) ** 2).sum(1))
    order, left = [0], list(range(1, len(points)))
    while left:
        last = points[order[-1]]
        k = min(left, key=lambda i: ((points[i] - last) ** 2).sum())
        order.append(k)
        left.remove(k)
    return [tuple(points[k]) for k in order]


def explore_home(layers, rooms=None, seed: int = 0, steps: int = 4, range_m: float = 2.5,
                 coverage: float = 0.65, resolution: float = RESOLUTION_M):
    """A robot drives from a random room through the doorways (rooms: the home's HomeRoom list, or
    None for a map without one, such as a Gibson floor: then through points spread over its floor)
    and stops once it has seen `coverage` of the free space. -> (observed masks bool (H, W), one
    per step, growing; path (N, 2) int cells, the poses it drove through)."""
    rng = np.random.default_rng(seed + 104729)
    shape = layers.shape[1:]
    free = free_space_of_rooms(rooms, shape) if rooms else free_space_of_layers(layers)
    # the robot keeps its radius from walls and furniture; a map's floor (no room list) is
    # already the navigable area, a little inside the walls
    keep_off = _cells(0.3 if rooms else 0.1, resolution)
    nav = ndimage.binary_erosion(free & ~layers[1:].any(0), iterations=keep_off, border_value=0)
    if not nav.any():
        nav = free & ~layers[1:].any(0)
    if not nav.any():
        return [np.zeros(shape, bool) for _ in range(steps)], np.zeros((0, 2), np.int64)
    comp, _ = ndimage.label(nav, structure=np.ones((3, 3)))
    nav = comp == np.bincount(comp[nav]).argmax()  # the largest connected part
    points = _waypoints_of_rooms(rooms, nav, rng) if rooms else _waypoints_spread(nav, rng)
    graph, index = _grid_graph(nav)
    path = _route(graph, index, np.argwhere(nav), points) if len(points) > 1 else np.asarray(points)
    radius = range_m / resolution
    every = max(1, _cells(0.25, resolution))
    seen, snaps = np.zeros(shape, bool), []
    target = coverage * free.sum()
    for i in range(0, len(path), every):
        seen |= visible(free, path[i][0], path[i][1], radius)
        snaps.append((i, seen.copy()))
        if seen[free].sum() >= target:
            break
    ends = np.linspace(0, len(snaps) - 1, steps + 1)[1:].round().astype(int)
    return [snaps[e][1] for e in ends], path[:snaps[-1][0] + 1]


def goal_to_find(layers, observed) -> str:
    """The object category with the most cells the robot has not seen (a goal worth completing)."""
    unseen = (layers[1:] & ~observed[None]).reshape(NUM_LAYERS - 1, -1).sum(1)
    return LAYER_NAMES[1 + int(unseen.argmax())]
