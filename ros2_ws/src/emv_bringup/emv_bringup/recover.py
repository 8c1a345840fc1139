"""``bag_recover BAG [--out DIR]``: a complete bag from one whose recorder was killed.

After SIGKILL (or a power cut) the recorder leaves an MCAP file without
summary and footer and no metadata.yaml: the ``mcap`` stream reader still
reads every chunk that was closed, but the rosbags reader (and ``ros2 bag``)
need the footer.  This tool streams the closed chunks (the last, open chunk
is lost) into a new rosbag2 folder written by :class:`emv_bringup.bag.Bag`,
with the same topics, types, offered QoS and time stamps, like
``ros2 bag reindex`` does for an intact file.
"""

import argparse
import sys
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2.metadata import parse_qos

from emv_bringup.bag import Bag, BagError

__all__ = ['main', 'recover']


def recover(bag, out=None):
    """Rewrite the closed chunks of ``bag`` into ``out`` (default ``<bag>_recovered``).

    Returns ``{topic: messages recovered}``; raises :class:`BagError` when
    ``bag`` holds no single .mcap file or ``out`` exists.
    """
    bag = Path(bag)
    files = sorted(bag.glob('*.mcap'))
    if len(files) != 1:
        raise BagError(f'{bag}: expected one .mcap file, found {len(files)}')
    new = Bag(Path(out) if out else bag.with_name(bag.name + '_recovered'))
    schemas, connections, counts = {}, {}, {}
    try:
        with files[0].open('rb') as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel) and record.id not in connections:
                        msgtype = schemas[record.schema_id].name
                        offered = parse_qos(record.metadata.get('offered_qos_profiles', ''))
                        connections[record.id] = new.add_topic(record.topic, msgtype, offered)
                        counts[record.topic] = 0
                    elif isinstance(record, Message) and record.channel_id in connections:
                        conn = connections[record.channel_id]
                        new.write(conn, record.log_time, record.data)
                        counts[conn.topic] += 1
            except (McapError, EOFError, ValueError):
                pass   # the truncated tail: the chunk that was open when the recorder died
    finally:
        new.close()
    return counts


def main(argv=None):
    """Entry point of the ``bag_recover`` executable."""
    ap = argparse.ArgumentParser(prog='bag_recover', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='rosbag2 folder left by a killed recorder')
    ap.add_argument('--out', help='new bag folder (default: <bag>_recovered)')
    a = ap.parse_args(argv)
    try:
        counts = recover(a.bag, a.out)
    except BagError as err:
        print(f'bag_recover: {err}', file=sys.stderr)
        return 2
    for topic, n in sorted(counts.items()):
        print(f'{n:>9}  {topic}')
    print(f'bag_recover: {sum(counts.values())} messages recovered')
    return 0


if __name__ == '__main__':
    sys.exit(main())
