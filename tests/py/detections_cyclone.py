#!/usr/bin/env python3
"""Cyclone DDS peer of tests/tests/detections.rs: a camera and a detector, as yolo_ros or Isaac
ROS would publish them, driving the densepcr node in `input:=detections` mode.

* publishes `sensor_msgs/Image` on `rt/image` and `vision_msgs/Detection2DArray` on
  `rt/detections` with the same stamps, one frame at a time, alternating which goes first;
* frame k holds two coloured objects with their boxes (class ids "chair" and "table", ids
  "a" and "b") and a box too small to reconstruct; every third frame's array is empty;
* subscribes `rt/densepcr/points_1024` and `rt/densepcr/detections_3d` and reports, per
  stamp, the cloud's size, fields and per-id point counts, and the 3-D boxes.

The vision_msgs IDL mirrors below are written from vision_msgs 4.1.1's .msg files, by hand.
Every observation is one JSON object per line on stdout. Needs CYCLONEDDS_URI pointing at a
loopback-only configuration (tests/py/cyclonedds-lo.xml).
"""

import argparse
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

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from interop_cyclone import Header, Image, PointCloud2, Time, dds_topic, emit  # noqa: E402


@dataclass
class Point(IdlStruct, typename='geometry_msgs::msg::dds_::Point_'):
    x: t.float64
    y: t.float64
    z: t.float64


@dataclass
class Quaternion(IdlStruct, typename='geometry_msgs::msg::dds_::Quaternion_'):
    x: t.float64
    y: t.float64
    z: t.float64
    w: t.float64


@dataclass
class Vector3(IdlStruct, typename='geometry_msgs::msg::dds_::Vector3_'):
    x: t.float64
    y: t.float64
    z: t.float64


@dataclass
class Pose(IdlStruct, typename='geometry_msgs::msg::dds_::Pose_'):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename='geometry_msgs::msg::dds_::PoseWithCovariance_'):
    pose: Pose
    covariance: t.array[t.float64, 36]


@dataclass
class Point2D(IdlStruct, typename='vision_msgs::msg::dds_::Point2D_'):
    x: t.float64
    y: t.float64


@dataclass
class Pose2D(IdlStruct, typename='vision_msgs::msg::dds_::Pose2D_'):
    position: Point2D
    theta: t.float64


@dataclass
class BoundingBox2D(IdlStruct, typename='vision_msgs::msg::dds_::BoundingBox2D_'):
    center: Pose2D
    size_x: t.float64
    size_y: t.float64


@dataclass
class ObjectHypothesis(IdlStruct, typename='vision_msgs::msg::dds_::ObjectHypothesis_'):
    class_id: str
    score: t.float64


@dataclass
class ObjectHypothesisWithPose(IdlStruct, typename='vision_msgs::msg::dds_::ObjectHypothesisWithPose_'):
    hypothesis: ObjectHypothesis
    pose: PoseWithCovariance


@dataclass
class Detection2D(IdlStruct, typename='vision_msgs::msg::dds_::Detection2D_'):
    header: Header
    results: t.sequence[ObjectHypothesisWithPose]
    bbox: BoundingBox2D
    id: str


@dataclass
class Detection2DArray(IdlStruct, typename='vision_msgs::msg::dds_::Detection2DArray_'):
    header: Header
    detections: t.sequence[Detection2D]


@dataclass
class BoundingBox3D(IdlStruct, typename='vision_msgs::msg::dds_::BoundingBox3D_'):
    center: Pose
    size: Vector3


@dataclass
class Detection3D(IdlStruct, typename='vision_msgs::msg::dds_::Detection3D_'):
    header: Header
    results: t.sequence[ObjectHypothesisWithPose]
    bbox: BoundingBox3D
    id: str


@dataclass
class Detection3DArray(IdlStruct, typename='vision_msgs::msg::dds_::Detection3DArray_'):
    header: Header
    detections: t.sequence[Detection3D]


W, H = 160, 96
# (centre x, centre y, width, height, class id, detection id, colour)
OBJECTS = [(40.0, 48.0, 50.0, 60.0, 'chair', 'a', (200, 40, 40)),
           (115.0, 50.0, 60.0, 40.0, 'table', 'b', (40, 40, 200))]
TINY = (150.0, 10.0, 2.0, 2.0, 'cup', 'c', (0, 0, 0))


def hypothesis(class_id: str) -> ObjectHypothesisWithPose:
    pose = PoseWithCovariance(pose=Pose(position=Point(0.0, 0.0, 0.0), orientation=Quaternion(0.0, 0.0, 0.0, 1.0)),
                              covariance=[0.0] * 36)
    return ObjectHypothesisWithPose(hypothesis=ObjectHypothesis(class_id=class_id, score=0.9), pose=pose)


def frame(k: int, frame_id: str):
    header = Header(stamp=Time(2000 + k, 250), frame_id=frame_id)
    px = np.full((H, W, 3), 255, np.uint8)
    for cx, cy, w, h, _c, _i, colour in OBJECTS:
        x0, y0 = int(cx - w / 2), int(cy - h / 2)
        px[y0:y0 + int(h), x0:x0 + int(w)] = colour
    img = Image(header=header, height=H, width=W, encoding='rgb8', is_bigendian=0, step=W * 3,
                data=px.reshape(-1).tolist())
    dets = []
    if k % 3 != 2:
        for cx, cy, w, h, c, i, _colour in OBJECTS + [TINY]:
            box = BoundingBox2D(center=Pose2D(position=Point2D(cx, cy), theta=0.0), size_x=w, size_y=h)
            dets.append(Detection2D(header=header, results=[hypothesis(c)], bbox=box, id=i))
    return img, Detection2DArray(header=header, detections=dets)


def cloud_report(c: PointCloud2) -> dict:
    data = bytes(c.data)
    ids, finite = {}, True
    if c.width and c.point_step == 16 and len(data) == 16 * c.width * c.height:
        rec = np.frombuffer(data, dtype=np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('id', '<u4')]))
        finite = bool(np.isfinite(rec['x']).all() and np.isfinite(rec['z']).all())
        values, counts = np.unique(rec['id'], return_counts=True)
        ids = {str(int(v)): int(n) for v, n in zip(values, counts)}
    return dict(event='cloud', stamp=c.header.stamp.sec, frame_id=c.header.frame_id, width=c.width,
                height=c.height, point_step=c.point_step, data_len=len(data), finite=finite,
                fields=[[f.name, f.offset, f.datatype, f.count] for f in c.fields], ids=ids)


def boxes_report(a: Detection3DArray) -> dict:
    return dict(event='boxes', stamp=a.header.stamp.sec, frame_id=a.header.frame_id,
                ids=[d.id for d in a.detections],
                classes=[[r.hypothesis.class_id for r in d.results] for d in a.detections],
                headers=[d.header.stamp.sec for d in a.detections],
                sizes=[[d.bbox.size.x, d.bbox.size.y, d.bbox.size.z] for d in a.detections])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--frames', type=int, default=6)
    ap.add_argument('--frame-id', default='camera_optical_frame')
    ap.add_argument('--timeout', type=float, default=60.0)
    args = ap.parse_args()
    if not os.environ.get('CYCLONEDDS_URI'):
        emit(event='error', what='CYCLONEDDS_URI is not set (loopback-only config required)')
        return 2
    dp = DomainParticipant(int(os.environ.get('ROS_DOMAIN_ID', '0')))
    reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(10),
                   Policy.Durability.Volatile)
    clouds = DataReader(dp, Topic(dp, dds_topic('/densepcr/points_1024'), PointCloud2), qos=reliable)
    boxes = DataReader(dp, Topic(dp, dds_topic('/densepcr/detections_3d'), Detection3DArray), qos=reliable)
    images = DataWriter(dp, Topic(dp, dds_topic('/image'), Image), qos=reliable)
    detections = DataWriter(dp, Topic(dp, dds_topic('/detections'), Detection2DArray), qos=reliable)
    pubs = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    subs = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)
    emit(event='started')

    # Every frame is sent once (a re-sent stamp would be late for the node's pairing), so wait
    # until the node's readers and writers exist, and a little longer for the matching.
    want = {('subscription', 'rt/image'), ('subscription', 'rt/detections'),
            ('publication', 'rt/densepcr/points_1024'), ('publication', 'rt/densepcr/detections_3d')}
    seen = set()
    deadline = time.monotonic() + args.timeout
    while not want <= seen and time.monotonic() < deadline:
        for kind, reader in (('publication', pubs), ('subscription', subs)):
            for ep in reader.take(N=64):
                if ep.participant_key != dp.guid:
                    seen.add((kind, ep.topic_name))
                    if (kind, ep.topic_name) in want:
                        emit(event=kind, topic=ep.topic_name, type_name=ep.type_name)
        time.sleep(0.05)
    if not want <= seen:
        emit(event='timeout', waiting_for=sorted(map(list, want - seen)))
        return 1
    time.sleep(1.0)

    got_clouds, got_boxes, k = {}, {}, 0
    next_send = time.monotonic()
    while time.monotonic() < deadline:
        if k < args.frames and time.monotonic() >= next_send:
            img, dets = frame(k, args.frame_id)
            first, second = ((images, img), (detections, dets)) if k % 2 == 0 else ((detections, dets), (images, img))
            first[0].write(first[1])
            time.sleep(0.02)
            second[0].write(second[1])
            emit(event='sent', stamp=2000 + k, detections=len(dets.detections))
            k += 1
            next_send = time.monotonic() + 0.6
        for c in clouds.take(N=16):
            if c.header.stamp.sec not in got_clouds:
                got_clouds[c.header.stamp.sec] = cloud_report(c)
                emit(**got_clouds[c.header.stamp.sec])
        for a in boxes.take(N=16):
            if a.header.stamp.sec not in got_boxes:
                got_boxes[a.header.stamp.sec] = boxes_report(a)
                emit(**got_boxes[a.header.stamp.sec])
        if k == args.frames and len(got_clouds) == args.frames and len(got_boxes) == args.frames:
            emit(event='done')
            return 0
        time.sleep(0.02)
    emit(event='timeout', sent=k, clouds=sorted(got_clouds), boxes=sorted(got_boxes))
    return 1


if __name__ == '__main__':
    sys.exit(main())
