#!/usr/bin/env python3
"""Cyclone DDS peer of tests/tests/interop.rs: an independent DDS implementation (PyPI
`cyclonedds`, its own C library) drives the densepcr node in both directions.

* publishes `sensor_msgs/Image` on `rt/<ns>/image` (best effort, like a camera driver),
* subscribes the node's three `sensor_msgs/PointCloud2` levels (reliable),
* reads the DCPSPublication / DCPSSubscription builtin topics to report the DDS *type names*
  the node's writers and reader announce: Cyclone matches by structure, so a wrong name would
  still deliver data here while ROS 2 (which matches by name) would see nothing.

Every observation is one JSON object per line on stdout; the Rust test asserts on them.
Needs CYCLONEDDS_URI pointing at a loopback-only configuration (tests/py/cyclonedds-lo.xml).
"""

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


# The ROS 2 IDL mirrors, named as rosidl names them on the wire (`pkg::msg::dds_::Name_`).
@dataclass
class Time(IdlStruct, typename='builtin_interfaces::msg::dds_::Time_'):
    sec: t.int32
    nanosec: t.uint32


@dataclass
class Header(IdlStruct, typename='std_msgs::msg::dds_::Header_'):
    stamp: Time
    frame_id: str


@dataclass
class Image(IdlStruct, typename='sensor_msgs::msg::dds_::Image_'):
    header: Header
    height: t.uint32
    width: t.uint32
    encoding: str
    is_bigendian: t.uint8
    step: t.uint32
    data: t.sequence[t.uint8]


@dataclass
class PointField(IdlStruct, typename='sensor_msgs::msg::dds_::PointField_'):
    name: str
    offset: t.uint32
    datatype: t.uint8
    count: t.uint32


@dataclass
class PointCloud2(IdlStruct, typename='sensor_msgs::msg::dds_::PointCloud2_'):
    header: Header
    height: t.uint32
    width: t.uint32
    fields: t.sequence[PointField]
    is_bigendian: bool
    point_step: t.uint32
    row_step: t.uint32
    data: t.sequence[t.uint8]
    is_dense: bool


def emit(**kv) -> None:
    print(json.dumps(kv), flush=True)


def policy_name(qos, policy):
    """`Reliable`, `BestEffort`, `Volatile`, ... of an endpoint's QoS; None when not announced."""
    p = qos[policy] if policy in qos else None
    return type(p).__name__.rsplit(".", 1)[-1] if p is not None else None


def dds_topic(ros_name: str) -> str:
    return 'rt' + ros_name


def cloud_summary(topic: str, c: PointCloud2) -> dict:
    data = bytes(c.data)
    xyz = None
    finite = False
    if c.point_step >= 12 and len(data) == c.point_step * c.width * c.height:
        rec = np.frombuffer(data, dtype=np.uint8).reshape(-1, c.point_step)
        xyz = rec[:, :12].copy().view('<f4').reshape(-1, 3)
        finite = bool(np.isfinite(xyz).all())
    return dict(
        event='cloud', topic=topic, stamp=[c.header.stamp.sec, c.header.stamp.nanosec],
        frame_id=c.header.frame_id, height=c.height, width=c.width, point_step=c.point_step,
        row_step=c.row_step, is_bigendian=c.is_bigendian, is_dense=c.is_dense, data_len=len(data),
        fields=[[f.name, f.offset, f.datatype, f.count] for f in c.fields], finite=finite,
        spread=float(xyz.std()) if xyz is not None and len(xyz) else 0.0,
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--ns', default='', help='node namespace, e.g. /robot1 (empty: root)')
    ap.add_argument('--node', default='densepcr')
    ap.add_argument('--levels', default='1024,4096,16384')
    ap.add_argument('--stamp-sec', type=int, default=1234)
    ap.add_argument('--stamp-nanosec', type=int, default=567)
    ap.add_argument('--frame-id', default='cyclone_camera')
    ap.add_argument('--width', type=int, default=96)
    ap.add_argument('--height', type=int, default=72)
    ap.add_argument('--timeout', type=float, default=60.0)
    args = ap.parse_args()
    if not os.environ.get('CYCLONEDDS_URI'):
        emit(event='error', what='CYCLONEDDS_URI is not set (loopback-only config required)')
        return 2

    domain = int(os.environ.get('ROS_DOMAIN_ID', '0'))
    dp = DomainParticipant(domain)
    levels = [int(n) for n in args.levels.split(',')]
    image_topic = f'{args.ns}/image'
    cloud_topics = {n: f'{args.ns}/{args.node}/points_{n}' for n in levels}

    reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(5),
                   Policy.Durability.Volatile)
    sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)
    readers = {n: DataReader(dp, Topic(dp, dds_topic(name), PointCloud2), qos=reliable)
               for n, name in cloud_topics.items()}
    writer = DataWriter(dp, Topic(dp, dds_topic(image_topic), Image), qos=sensor)
    pubs = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    subs = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)

    emit(event='started', domain=domain, participant=str(dp.guid))
    w, h = args.width, args.height
    pixels = (np.arange(w * h * 3, dtype=np.uint32) * 7 % 251).astype(np.uint8)
    img = Image(header=Header(stamp=Time(args.stamp_sec, args.stamp_nanosec), frame_id=args.frame_id),
                height=h, width=w, encoding='rgb8', is_bigendian=0, step=w * 3, data=pixels.tolist())

    seen_endpoints = set()
    want_writers = {dds_topic(n) for n in cloud_topics.values()}
    want_reader = dds_topic(image_topic)
    got = {}
    deadline = time.monotonic() + args.timeout
    sent = 0
    while time.monotonic() < deadline:
        for kind, reader in (('publication', pubs), ('subscription', subs)):
            for ep in reader.take(N=64):
                mine = ep.participant_key == dp.guid
                topic = ep.topic_name
                interesting = (kind == 'publication' and topic in want_writers) or \
                              (kind == 'subscription' and topic == want_reader)
                if interesting and not mine and (kind, topic, ep.type_name) not in seen_endpoints:
                    seen_endpoints.add((kind, topic, ep.type_name))
                    emit(event=kind, topic=topic, type_name=ep.type_name,
                         reliability=policy_name(ep.qos, Policy.Reliability),
                         durability=policy_name(ep.qos, Policy.Durability))
        for n, reader in readers.items():
            for c in reader.take(N=16):
                if c.header.stamp.sec == args.stamp_sec and n not in got:
                    got[n] = cloud_summary(cloud_topics[n], c)
                    emit(**got[n])
        if len(got) == len(levels) and any(k[0] == 'subscription' for k in seen_endpoints) \
                and len([k for k in seen_endpoints if k[0] == 'publication']) >= len(levels):
            emit(event='done', images_sent=sent)
            return 0
        writer.write(img)
        sent += 1
        time.sleep(0.1)
    emit(event='timeout', images_sent=sent, levels_received=sorted(got),
         endpoints=sorted(map(list, seen_endpoints)))
    return 1


if __name__ == '__main__':
    sys.exit(main())
