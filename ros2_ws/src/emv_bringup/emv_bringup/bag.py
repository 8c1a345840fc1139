"""Rosbag2 writing for the recorder, without ROS: MCAP storage, zstd chunks.

A :class:`Bag` is a rosbag2 folder (metadata.yaml version 9) written by the
``rosbags`` writer with MCAP storage and zstd chunk compression
(``CompressionMode.STORAGE``: the chunks are compressed, the messages stay
plain CDR, so Foxglove Studio, PlotJuggler and ``ros2 bag`` read it; rosbag2
reports such storage-level compression as empty ``compression_format`` /
``compression_mode``, as the writer does).  Schemas are the complete ros2msg
definitions and RIHS01 hashes of the rosbags Jazzy type store.

rosbags 0.11 writes ``ros_distro: rosbags`` into metadata.yaml and into the
MCAP's ``rosbag2`` metadata record and offers no option for it;
:class:`_DistroWriter` sets the real distro in both (through the YAML of
the two, not by editing MCAP bytes).
"""

from io import StringIO
from pathlib import Path

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, TypesysError, get_typestore, get_types_from_msg
from ruamel.yaml import YAML

__all__ = ['Bag', 'BagError', 'ROS_DISTRO', 'qos_from_profile', 'subscription_policy']

ROS_DISTRO = 'jazzy'
_INFO = 'rosbag2_bagfile_information'


class BagError(ValueError):
    """The bag cannot be created, or a topic cannot be recorded into it."""


def _yaml():
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    return yaml


def _with_distro(text, distro):
    """``text`` (YAML of the inner metadata dict) with ``ros_distro`` set."""
    yaml = _yaml()
    data = yaml.load(text)
    data['ros_distro'] = distro
    out = StringIO()
    yaml.dump(data, out)
    return out.getvalue().strip()


class _DistroWriter(Writer):
    """rosbags :class:`Writer` that records ``ros_distro`` instead of 'rosbags'."""

    def __init__(self, path, *, ros_distro, **kwargs):
        super().__init__(path, **kwargs)
        self.ros_distro = ros_distro

    def close(self):
        storage = self.storage
        close_storage = storage.close
        # the MCAP 'rosbag2' metadata record: serialized_metadata
        storage.close = lambda version, text: close_storage(version,
                                                             _with_distro(text, self.ros_distro))
        super().close()
        # metadata.yaml, replaced atomically as the writer does
        yaml = _yaml()
        data = yaml.load(self.metapath.read_text('utf8'))
        data[_INFO]['ros_distro'] = self.ros_distro
        tmp = self.metapath.with_suffix('.yaml.tmp')
        with tmp.open('w', encoding='utf8') as f:
            yaml.dump(data, f)
        tmp.replace(self.metapath)


def _enum(cls, policy):
    """rosbags enum member named as an rclpy policy, or of an rmw value (else UNKNOWN)."""
    name = getattr(policy, 'name', None)
    if name is not None:
        return cls.__members__.get(name.upper(), cls.UNKNOWN)
    try:
        return cls(int(policy))   # rosbags' values are rmw's
    except (TypeError, ValueError):
        return cls.UNKNOWN


def _time(duration):
    ns = int(getattr(duration, 'nanoseconds', duration))
    return QosTime(*divmod(ns, 1_000_000_000))


def qos_from_profile(profile):
    """rosbags :class:`Qos` of an offered profile (an ``rclpy.qos.QoSProfile``).

    Policies map by name, durations (``.nanoseconds``) to ``(sec, nsec)``;
    rmw's infinite duration 2**63 - 1 ns becomes rosbag2's 9223372036 s +
    854775807 ns.
    """
    return Qos(_enum(QosHistory, profile.history), int(profile.depth),
               _enum(QosReliability, profile.reliability),
               _enum(QosDurability, profile.durability), _time(profile.deadline),
               _time(profile.lifespan), _enum(QosLiveliness, profile.liveliness),
               _time(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def subscription_policy(offered):
    """``(reliable, transient_local)`` of a reader matching every offered :class:`Qos`.

    A reliable reader does not match a best-effort writer, nor a
    transient-local reader a volatile one (rosbag2 adapts the same way), so
    each is requested only when all publishers offer it.
    """
    reliable = bool(offered) and all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == QosDurability.TRANSIENT_LOCAL
                                    for q in offered)
    return reliable, latched


class Bag:
    """A new rosbag2 folder with MCAP storage, written through ``rosbags``.

    Parameters
    ----------
    path : str or Path
        Bag folder; must not exist (the writer never overwrites).
    compression : bool
        zstd chunk compression.
    custom_data : dict of str, optional
        Written to metadata.yaml ``custom_data``.

    ``write(connection, timestamp_ns, cdr_bytes)`` is the writer's own
    method, bound once for the recorder's callbacks.
    """

    def __init__(self, path, compression=True, custom_data=None, ros_distro=ROS_DISTRO):
        path = Path(path)
        if path.exists():
            raise BagError(f'{path} exists already; the recorder never overwrites a bag')
        self.path = path
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = _DistroWriter(path, version=9, storage_plugin=StoragePlugin.MCAP,
                                     ros_distro=ros_distro)
        if compression:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, str(value))
        try:
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(str(err)) from err
        self.connections = {}
        self.write = self._writer.write
        self.closed = False

    def knows(self, msgtype):
        """Whether the type store has ``msgtype`` (``pkg/msg/Name``)."""
        return msgtype in self.typestore.fielddefs

    def register_msg(self, msgtype, text):
        """Add ``msgtype`` from its .msg ``text`` (its field types must be known)."""
        self.typestore.register(get_types_from_msg(text, msgtype))

    def add_topic(self, topic, msgtype, offered=()):
        """Connection of a new topic with the offered rosbags :class:`Qos` profiles.

        Raises :class:`BagError` when the type (or a field type) is unknown.
        """
        if topic in self.connections:
            raise BagError(f'{topic} is recorded already')
        try:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                               offered_qos_profiles=list(offered))
        except (KeyError, TypesysError, WriterError) as err:
            raise BagError(f'{topic}: cannot record type {msgtype}: {err!r}') from err
        self.connections[topic] = conn
        return conn

    def counts(self):
        """``{topic: messages written}``."""
        counts = self._writer.counts
        return {t: counts[c.id] for t, c in self.connections.items()}

    def close(self):
        """Finish the MCAP file and write metadata.yaml (idempotent)."""
        if not self.closed:
            self.closed = True
            self._writer.close()
