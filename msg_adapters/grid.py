"""nav_msgs/OccupancyGrid geometry and data as plain Python values and numpy arrays.

Duck-typed: works on rclpy-generated messages (data is an array.array('b')) and on
rosbags typestore dataclasses (data is a numpy int8 array) without importing either.
"""

import array
import dataclasses
import math
import operator

import numpy as np

from msg_adapters.errors import DataLengthError, GeometryError, LabelRangeError

UINT32_MAX = 2**32 - 1
IDENTITY_POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def _geometry_error(message):
    return GeometryError(f'invalid map geometry: {message}')


def _to_dimension(name, value):
    try:
        value = operator.index(value)
    except TypeError:
        raise _geometry_error(f'{name} must be an integer, got {value!r}') from None
    if not 0 < value <= UINT32_MAX:
        raise _geometry_error(f'{name} must be in 1..{UINT32_MAX}, got {value}')
    return value


def _to_resolution(value):
    try:
        # MapMetaData.resolution is float32 on the wire: rounding here makes a GridInfo
        # compare equal to the one read back from any transported or recorded message.
        with np.errstate(over='ignore'):
            resolution = float(np.float32(value))
    except (TypeError, ValueError, OverflowError):
        raise _geometry_error(f'resolution must be a number, got {value!r}') from None
    if not (math.isfinite(resolution) and resolution > 0.0):
        raise _geometry_error(f'resolution must be finite and > 0, got {value!r}')
    return resolution


def _to_origin(value):
    try:
        origin = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise _geometry_error(f'origin must be 7 numbers, got {value!r}') from None
    if len(origin) != 7 or not all(math.isfinite(v) for v in origin):
        raise _geometry_error(f'origin must be 7 finite numbers (x y z qx qy qz qw), got {value!r}')
    return origin


@dataclasses.dataclass(frozen=True)
class GridInfo:
    """Validated geometry, frame and stamp of one grid; every instance describes a real grid."""

    width: int
    height: int
    resolution: float
    origin: tuple = IDENTITY_POSE  # x, y, z, qx, qy, qz, qw
    frame_id: str = ''
    stamp: tuple = (0, 0)  # sec, nanosec

    def __post_init__(self):
        sec, nanosec = self.stamp
        normalized = {
            'width': _to_dimension('width', self.width),
            'height': _to_dimension('height', self.height),
            'resolution': _to_resolution(self.resolution),
            'origin': _to_origin(self.origin),
            'frame_id': str(self.frame_id),
            'stamp': (int(sec), int(nanosec)),
        }
        for name, value in normalized.items():
            object.__setattr__(self, name, value)  # frozen: normalized once, here

    @property
    def shape(self):
        """Array shape of the data: rows are y, columns are x."""
        return (self.height, self.width)

    @property
    def num_cells(self):
        return self.width * self.height

    @property
    def yaw(self):
        """The origin's rotation about z (radians): the grid's +column axis against the frame's +x."""
        _, _, _, qx, qy, qz, qw = self.origin
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    def same_geometry(self, other):
        """True when both grids cover the same cells in the same frame (stamps may differ)."""
        return (self.width, self.height, self.resolution, self.origin, self.frame_id) == (
            other.width, other.height, other.resolution, other.origin, other.frame_id)


def grid_info(msg, max_cells=None):
    """Read and validate the geometry of an OccupancyGrid; raises GeometryError."""
    meta = msg.info
    position, orientation = meta.origin.position, meta.origin.orientation
    stamp = msg.header.stamp
    info = GridInfo(
        width=meta.width,
        height=meta.height,
        resolution=meta.resolution,
        origin=(position.x, position.y, position.z,
                orientation.x, orientation.y, orientation.z, orientation.w),
        frame_id=msg.header.frame_id,
        stamp=(stamp.sec, stamp.nanosec),
    )
    if max_cells is not None and info.num_cells > max_cells:
        raise _geometry_error(
            f'{info.width} x {info.height} = {info.num_cells} cells exceeds max_cells={max_cells}')
    return info


def _data_as_int8(data):
    """View data as int8 without copying when it already is int8 (array.array('b') or numpy)."""
    if isinstance(data, (bytes, bytearray, memoryview)) or (
            isinstance(data, array.array) and data.typecode == 'b'):
        return np.frombuffer(data, dtype=np.int8)
    return to_int8(data)


def to_int8(values):
    """Integer values as int8; raises LabelRangeError for values an int8 cannot hold."""
    values = np.asarray(values)
    if values.dtype == np.int8:
        return values
    if values.dtype.kind not in 'biu' and values.size:
        raise LabelRangeError(f'grid values must be integers, got dtype {values.dtype}')
    if values.size and (values.min() < -128 or values.max() > 127):
        raise LabelRangeError('grid values must fit int8 (-128..127)')
    return values.astype(np.int8)


def grid_values(msg, info=None):
    """Cells of an OccupancyGrid as an int8 (height, width) array, a view of msg.data if possible.

    The view shares memory with the message: copy it before changing either.
    """
    if info is None:
        info = grid_info(msg)
    values = _data_as_int8(msg.data)
    if values.ndim != 1 or values.size != info.num_cells:
        raise DataLengthError(
            f'data holds {values.size} cells, width * height = '
            f'{info.width} * {info.height} = {info.num_cells}')
    return values.reshape(info.shape)


def fill_grid(msg, info, values):
    """Write info and values (shape (height, width)) into an OccupancyGrid of either flavour."""
    values = to_int8(values)
    if values.shape != info.shape:
        raise DataLengthError(f'values have shape {values.shape}, info says {info.shape}')
    msg.header.frame_id = info.frame_id
    for stamp in (msg.header.stamp, msg.info.map_load_time):
        stamp.sec, stamp.nanosec = info.stamp
    meta = msg.info
    meta.width, meta.height, meta.resolution = info.width, info.height, info.resolution
    position, orientation = meta.origin.position, meta.origin.orientation
    (position.x, position.y, position.z,
     orientation.x, orientation.y, orientation.z, orientation.w) = info.origin
    if dataclasses.is_dataclass(msg):  # rosbags: primitive sequences are numpy arrays
        msg.data = values.flatten()
    else:  # rclpy: filling from bytes is far faster than from a numpy array
        msg.data = array.array('b', values.tobytes())
    return msg
