#!/usr/bin/env python3
"""Read an MCAP file or rosbag2 directory with independent readers and print what they see.

Used by bags/tests/python_readers.rs. Readers:
  * `mcap` (Foxglove's Python reader): header profile, schemas, channels + metadata, statistics,
    the `rosbag2` metadata record.
  * `mcap-ros2-support`: decodes every message from the schema text stored in the file.
  * `rosbags` (`AnyReader`, no default typestore, so it too parses the schema texts in the
    file): topics, types, QoS, every message decoded and re-serialised.
Both decoders must agree field by field on every message; the script exits 1 if they do not.
A single .mcap is handed to rosbags as a bag directory whose metadata.yaml is the
`serialized_metadata` of the file's own `rosbag2` record (what rosbag2 itself reads).

Usage: read_bag.py PATH  ->  JSON on stdout.
"""
import dataclasses
import hashlib
import json
import pathlib
import sys
import tempfile

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader


def canon(o):
    if isinstance(o, (bool, int, str)) or o is None:
        return o
    if isinstance(o, float):
        return repr(o)
    if isinstance(o, (bytes, bytearray, memoryview)):
        return list(bytes(o))
    if isinstance(o, np.ndarray):
        return [canon(x) for x in o.tolist()]
    if isinstance(o, (list, tuple)):
        return [canon(x) for x in o]
    if dataclasses.is_dataclass(o):
        return {f.name: canon(getattr(o, f.name)) for f in dataclasses.fields(o) if not f.name.startswith('_') and not f.name.isupper()}
    slots = getattr(o, '__slots__', None)
    if slots is not None:
        return {s: canon(getattr(o, s)) for s in slots if not s.startswith('_') and not s.isupper()}
    raise TypeError(f'cannot canonicalise {type(o)}')


def header_of(msg):
    h = getattr(msg, 'header', None)
    if h is None:
        c = getattr(msg, 'clock', None)
        return None if c is None else {'sec': c.sec, 'nanosec': c.nanosec, 'frame_id': None}
    return {'sec': h.stamp.sec, 'nanosec': h.stamp.nanosec, 'frame_id': h.frame_id}


def mcap_files(path):
    p = pathlib.Path(path)
    return sorted(p.glob('*.mcap')) if p.is_dir() else [p]


def read_mcap(files):
    out = {'files': [], 'messages': []}
    for f in files:
        with open(f, 'rb') as s:
            r = make_reader(s, decoder_factories=[DecoderFactory()])
            summary = r.get_summary()
            stats = summary.statistics if summary else None
            info = {
                'profile': r.get_header().profile,
                'library': r.get_header().library,
                'schemas': {str(k): {'name': v.name, 'encoding': v.encoding, 'data': v.data.decode()}
                            for k, v in (summary.schemas.items() if summary else [])},
                'channels': {str(k): {'topic': v.topic, 'message_encoding': v.message_encoding,
                                      'schema_id': v.schema_id, 'metadata': dict(v.metadata)}
                             for k, v in (summary.channels.items() if summary else [])},
                'statistics': None if stats is None else {
                    'message_count': stats.message_count, 'chunk_count': stats.chunk_count,
                    'message_start_time': stats.message_start_time, 'message_end_time': stats.message_end_time,
                    'channel_message_counts': {str(k): v for k, v in stats.channel_message_counts.items()}},
                'metadata': {m.name: dict(m.metadata) for m in r.iter_metadata()},
                'chunk_compression': sorted({c.compression for c in (summary.chunk_indexes if summary else [])}),
            }
            out['files'].append(info)
            for schema, channel, message, decoded in r.iter_decoded_messages(log_time_order=True):
                out['messages'].append({
                    'topic': channel.topic, 'type': schema.name, 'log_time': message.log_time,
                    'publish_time': message.publish_time, 'sha256': hashlib.sha256(message.data).hexdigest(),
                    'header': header_of(decoded), 'fields': canon(decoded)})
    return out


def read_rosbags(path, files):
    p = pathlib.Path(path)
    with tempfile.TemporaryDirectory() as tmp:
        if not p.is_dir():
            with open(p, 'rb') as s:
                meta = {m.name: m.metadata for m in make_reader(s).iter_metadata()}
            serialized = meta['rosbag2']['serialized_metadata']
            bag = pathlib.Path(tmp) / 'bag'
            bag.mkdir()
            (bag / p.name).symlink_to(p.resolve())
            body = '\n'.join('  ' + line for line in serialized.splitlines())
            (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n' + body + '\n')
            p = bag
        out = {'topics': {}, 'messages': []}
        with AnyReader([p]) as reader:
            for c in reader.connections:
                out['topics'][c.topic] = {
                    'msgtype': c.msgtype, 'count': c.msgcount,
                    'qos': [{'history': q.history.name.lower(), 'depth': q.depth,
                             'reliability': q.reliability.name.lower(), 'durability': q.durability.name.lower(),
                             'deadline': [q.deadline.sec, q.deadline.nsec], 'lifespan': [q.lifespan.sec, q.lifespan.nsec],
                             'liveliness': q.liveliness.name.lower(),
                             'liveliness_lease_duration': [q.liveliness_lease_duration.sec, q.liveliness_lease_duration.nsec],
                             'avoid_ros_namespace_conventions': q.avoid_ros_namespace_conventions}
                            for q in c.ext.offered_qos_profiles]}
            for c, timestamp, raw in reader.messages():
                msg = reader.deserialize(raw, c.msgtype)
                again = reader.typestore.serialize_cdr(msg, c.msgtype)
                out['messages'].append({
                    'topic': c.topic, 'log_time': timestamp, 'sha256': hashlib.sha256(raw).hexdigest(),
                    'reserialized_sha256': hashlib.sha256(again).hexdigest(),
                    'header': header_of(msg), 'fields': canon(msg)})
    return out


def main():
    path = sys.argv[1]
    files = mcap_files(path)
    m = read_mcap(files)
    rb = read_rosbags(path, files)
    disagree = 0
    for a, b in zip(m['messages'], rb['messages']):
        if (a['topic'], a['log_time'], a['sha256'], a['fields']) != (b['topic'], b['log_time'], b['sha256'], b['fields']):
            if not disagree:
                print('first disagreement:', json.dumps(a)[:1500], '\n', json.dumps(b)[:1500], file=sys.stderr)
            disagree += 1
    if len(m['messages']) != len(rb['messages']):
        disagree += 1
    for x in m['messages'] + rb['messages']:
        del x['fields']
    json.dump({'mcap': m, 'rosbags': rb, 'readers_disagree': disagree}, sys.stdout)
    sys.exit(1 if disagree else 0)


if __name__ == '__main__':
    main()
