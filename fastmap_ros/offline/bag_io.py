"""rosbag2 reading and writing for the offline tools (rosbags 0.11, no ROS runtime).

InputBag: a rosbag2 directory or a single .mcap / .db3 file (versions 8 and 9) whose read errors
all become a one-line BagError. OutputBag: a new bag written to a hidden temporary path beside
its destination and renamed into place only once it is complete, so an interrupted run never
leaves an output that looks finished. Copied connections keep topic, type, message definition,
type hash, serialization format and offered QoS profiles; messages are copied as raw bytes.
"""
import os
import shutil
from pathlib import Path

import numpy as np
from rosbags.interfaces import (MessageDefinitionFormat, Nodetype, Qos, QosDurability, QosHistory,
                                QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, get_types_from_msg, Stores

GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
STRING_TYPE = 'std_msgs/msg/String'
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
FILE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}  # single-file bags
_NUMPY_TYPES = {name: np.dtype(name) for name in (
    'bool', 'int8', 'int16', 'int32', 'int64', 'uint8', 'uint16', 'uint32', 'uint64',
    'float32', 'float64')} | {'byte': np.dtype('uint8'), 'char': np.dtype('uint8'),
                              'octet': np.dtype('uint8')}
UNKNOWN_HASH = 'RIHS01_' + '0' * 64  # rosbags needs some hash; all zeros says "not known"
_ZERO = QosTime(0, 0)  # rmw "unspecified": no deadline, lifespan or lease
# what the completer node offers on its outputs: a player re-latches them for late subscribers
LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)


class BagError(Exception):
    """A bag that cannot be read or written; str() is a one-line message for the user."""


def describe_error(err: BaseException) -> str:
    """'Type: message' of an exception, on one line."""
    text = ' '.join(str(err).split()) or type(err).__name__
    return text if text.startswith(type(err).__name__) else f'{type(err).__name__}: {text}'


def empty_message(msgtype: str, store=TYPESTORE):
    """A rosbags message of msgtype with every field zero, empty or false (nested alike)."""
    _, fields = store.fielddefs[msgtype]
    return store.types[msgtype](**{name: _empty_field(desc, store) for name, desc in fields})


def _empty_field(desc, store):
    kind, detail = desc
    if kind == Nodetype.NAME:
        return empty_message(detail, store)
    if kind == Nodetype.BASE:
        name = detail[0]
        return '' if name in ('string', 'wstring') else False if name == 'bool' else \
            0.0 if name.startswith('float') else 0
    (sub_kind, sub), length = detail  # an array (fixed length) or a sequence (empty here)
    count = length if kind == Nodetype.ARRAY else 0
    if sub_kind == Nodetype.BASE and sub[0] in _NUMPY_TYPES:  # rosbags keeps these in numpy
        return np.zeros(count, _NUMPY_TYPES[sub[0]])
    return [_empty_field((sub_kind, sub), store) for _ in range(count)]


def empty_grid():
    """An empty rosbags nav_msgs/OccupancyGrid, for msg_adapters.fill_grid to fill."""
    return empty_message(GRID_TYPE)


def serialize(msg, msgtype: str = GRID_TYPE) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def deserialize(raw: bytes, msgtype: str):
    return TYPESTORE.deserialize_cdr(raw, msgtype)


def type_hash(conn) -> str:
    """The RIHS01 type hash of a connection: recorded, else computed from the bag's own message
    definition, else from the Jazzy type store; UNKNOWN_HASH if none of them knows the type."""
    if conn.digest:
        return conn.digest
    if conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
        try:
            store = get_typestore(Stores.EMPTY)
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            return store.hash_rihs01(conn.msgtype)
        except Exception:  # an unparsable definition: fall through to the known types
            pass
    try:
        return TYPESTORE.hash_rihs01(conn.msgtype)
    except Exception:
        return UNKNOWN_HASH


def storage_of(path: Path) -> str:
    """'mcap' or 'sqlite3' for a single bag file or a rosbag2 directory (from its files)."""
    if path.is_file():
        return FILE_SUFFIXES.get(path.suffix, '')
    suffixes = {p.suffix for p in path.glob('*')}
    return 'mcap' if '.mcap' in suffixes else 'sqlite3' if '.db3' in suffixes else ''


def looks_like_bag(path: Path) -> bool:
    """True for a single .mcap / .db3 file or a directory with a rosbag2 metadata.yaml."""
    if path.is_file():
        return path.suffix in FILE_SUFFIXES
    return path.is_dir() and (path / 'metadata.yaml').is_file()


class InputBag:
    """A bag opened for reading; every failure of the reader raises BagError naming the problem."""

    def __init__(self, path):
        self.path = Path(path)
        self._reader = None
        self.storage = ''

    def _fail(self, err, doing='read'):
        hint = ''
        if isinstance(err, FileNotFoundError) and 'metadata' in str(err):
            hint = ' (a recording cut short has no metadata.yaml: pass its .mcap/.db3 file instead)'
        return BagError(f'cannot {doing} bag {self.path}: {describe_error(err)}{hint}'
                        + ('' if hint else ' (truncated or corrupt?)'))

    def __enter__(self):
        if not self.path.exists():
            raise BagError(f'input bag {self.path} does not exist')
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as e:  # rosbags, apsw, zstd, OS and YAML errors alike
            self._reader = None
            raise self._fail(e, 'open') from None
        self.storage = storage_of(self.path)
        return self

    def __exit__(self, *exc):
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:
                pass
            self._reader = None
        return False

    @property
    def connections(self):
        return list(self._reader.connections)

    @property
    def custom_data(self) -> dict:
        custom = getattr(self._reader.storage.metadata, 'custom', None) or {}
        return {str(k): str(v) for k, v in custom.items()}

    def messages(self, connections=()):
        """(connection, log time ns, raw bytes) in log-time order. A full pass (no connections
        given) also checks that every message the bag's index lists was read."""
        try:
            it = iter(self._reader.messages(connections))
        except Exception as e:
            raise self._fail(e) from None
        counts = {}
        while True:
            try:
                conn, timestamp, raw = next(it)
            except StopIteration:
                break
            except Exception as e:
                raise self._fail(e) from None
            counts[conn.id] = counts.get(conn.id, 0) + 1
            yield conn, timestamp, raw
        if not connections:
            for conn in self._reader.connections:
                if counts.get(conn.id, 0) < conn.msgcount:
                    raise BagError(
                        f'bag {self.path} is truncated or corrupt: its index lists '
                        f'{conn.msgcount} messages on {conn.topic}, only '
                        f'{counts.get(conn.id, 0)} could be read')


class OutputBag:
    """A bag being written. `path` ending in .mcap or .db3 becomes that single storage file;
    any other path a rosbag2 directory. Written under a hidden temporary folder beside `path`
    and moved to `path` by close(); abort() (or an exception inside `with`) leaves nothing."""

    def __init__(self, path, storage: str, force: bool = False):
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f'unknown storage {storage!r}; choose one of {", ".join(STORAGES)}')
        suffix_storage = FILE_SUFFIXES.get(self.path.suffix)
        if suffix_storage and suffix_storage != storage:
            raise BagError(f'output {self.path} names a {suffix_storage} file, '
                           f'but storage {storage} was asked for')
        self.storage = storage
        self.single_file = suffix_storage is not None
        if not self.path.parent.is_dir():
            raise BagError(f'output folder {self.path.parent} does not exist')
        if self.path.exists() or self.path.is_symlink():
            if not force:
                raise BagError(f'output {self.path} exists; pass --force to replace it')
            if not looks_like_bag(self.path):
                raise BagError(f'output {self.path} exists and is not a rosbag2 bag; '
                               'not replacing it even with --force')
        self.tmp_root = self.path.parent / f'.{self.path.name}.partial-{os.getpid()}'
        self._bag_dir = self.tmp_root / (self.path.stem if self.single_file else self.path.name)
        self._writer = None
        self.count = 0

    def __enter__(self):
        if self.tmp_root.exists():
            shutil.rmtree(self.tmp_root)
        self.tmp_root.mkdir()
        try:  # an interrupt before `with` has entered gets no __exit__: drop the staging folder here
            self._writer = Writer(self._bag_dir, version=9, storage_plugin=STORAGES[self.storage])
            if self.storage == 'mcap':
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            try:
                self._writer.open()
            except Exception as e:
                raise BagError(f'cannot write {self.path}: {describe_error(e)}') from None
        except BaseException:
            self.abort()
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def copy_connection(self, conn):
        """A connection in this bag like `conn` of an input bag (definition, hash, QoS)."""
        msgdef = conn.msgdef.data if conn.msgdef.format != MessageDefinitionFormat.NONE else None
        if msgdef is None:
            try:
                msgdef = TYPESTORE.generate_msgdef(conn.msgtype, ros_version=2)[0]
            except Exception:
                msgdef = ''  # type and definition unknown: the raw messages are still copied
        return self._writer.add_connection(
            conn.topic, conn.msgtype, msgdef=msgdef, rihs01=type_hash(conn),
            serialization_format=conn.ext.serialization_format,
            offered_qos_profiles=conn.ext.offered_qos_profiles)

    def add_topic(self, topic: str, msgtype: str = GRID_TYPE, qos: Qos = LATCHED_QOS):
        return self._writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                           offered_qos_profiles=[qos])

    def set_custom_data(self, data: dict):
        for key, value in data.items():
            self._writer.set_custom_data(key, value)

    def write(self, conn, timestamp: int, data: bytes):
        self._writer.write(conn, timestamp, data)
        self.count += 1

    def close(self):
        """Finish the bag and move it to its destination (replacing an old one)."""
        try:
            self._writer.close()
            self._writer = None
            src = self._bag_dir / f'{self._bag_dir.name}{self.path.suffix}' if self.single_file \
                else self._bag_dir
            if self.path.is_dir() and not self.path.is_symlink():
                shutil.rmtree(self.path)  # --force: a directory cannot be replaced in one step
            elif not self.single_file and (self.path.exists() or self.path.is_symlink()):
                self.path.unlink()
            os.replace(src, self.path)  # a single file replaces an old one atomically
        except Exception as e:
            self.abort()
            raise BagError(f'cannot write {self.path}: {describe_error(e)}') from None
        shutil.rmtree(self.tmp_root, ignore_errors=True)

    def abort(self):
        """Drop everything written so far; the destination is left as it was."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:
                pass
        shutil.rmtree(self.tmp_root, ignore_errors=True)
