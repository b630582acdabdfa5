"""Errors for map messages that cannot be read as the project's map conventions.

All of them derive from MapFormatError (a ValueError), so a node can catch one type,
log the reason and drop the message instead of crashing.
"""


class MapFormatError(ValueError):
    """A map message (or array) does not follow the map conventions."""


class GeometryError(MapFormatError):
    """Width, height, resolution or origin cannot describe a grid."""


class DataLengthError(MapFormatError):
    """The data field does not hold exactly width * height cells."""


class LabelRangeError(MapFormatError):
    """Cell values lie outside the range the convention allows."""


class LayerMismatchError(MapFormatError):
    """Layer grids that should form one stack do not match each other."""
