#!/usr/bin/env python3
"""rclpy peer of tests/tests/interop.rs: a real ROS 2 Jazzy client (PyPI ros-jazzy-rclpy over
rmw_fastrtps_cpp, i.e. Fast DDS) looks at the densepcr node the way `ros2 node list`,
`ros2 topic info`, `ros2 param get/set` would, then drives it with images.

Steps (each reports one JSON object per line on stdout; the Rust test asserts on them):
  nodes        get_node_names_and_namespaces() once the node is listed
  graph        its publishers / subscriptions / services by node
  list_params  ListParameters, get_params: GetParameters of --get names
  clouds       the three levels for an image stamped --stamp-sec with frame --frame-id
  set_param    SetParameters frame_id := --set-frame-id, and a read-only one that must be refused
  clouds       (again) the levels of the next image, which must carry the new frame id
  diagnostics  one /diagnostics status of the node

Fast DDS is confined to loopback by its own XML profile (see `confine_fast_dds_to_loopback`), not
by ROS_LOCALHOST_ONLY / ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: in Jazzy those only stop
multicast and aim SPDP at 127.0.0.1, while the participant still announces unicast locators on
every interface (rmw_fastrtps adds an "any" metatraffic locator), so its peers send to them.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image, PointCloud2


# UDPv4 on 127.0.0.1 only: what the participant binds, announces (metatraffic and user unicast)
# and where it looks for peers (the well-known ports of participant ids 0..31); no multicast
# locator (a unicast metatraffic locator keeps Fast DDS from adding the default one), no SHM.
FAST_DDS_LOOPBACK_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="densepcr_interop_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <userTransports><transport_id>udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def confine_fast_dds_to_loopback(directory: str) -> None:
    """Points Fast DDS at FAST_DDS_LOOPBACK_PROFILE and keeps rmw from overriding it (before rclpy.init)."""
    path = os.path.join(directory, 'fastdds-loopback.xml')
    with open(path, 'w') as f:
        f.write(FAST_DDS_LOOPBACK_PROFILE)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path  # Fast DDS 2.x
    os.environ['FASTDDS_DEFAULT_PROFILES_FILE'] = path  # Fast DDS 3.x
    # SYSTEM_DEFAULT: rmw_fastrtps leaves discovery to the profile. ROS_LOCALHOST_ONLY=1 would
    # force LOCALHOST again, and static peers would add locators.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    for k in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER'):
        os.environ.pop(k, None)


def emit(**kv) -> None:
    print(json.dumps(kv), flush=True)


class Deadline(Exception):
    pass


class Probe:
    def __init__(self, args):
        self.args = args
        self.node = Node('interop_probe')
        self.deadline = time.monotonic() + args.timeout
        self.ns = args.ns or '/'
        self.fqn = (args.ns.rstrip('/') + '/' + args.node)
        self.levels = [int(n) for n in args.levels.split(',')]
        self.cloud_topics = {n: f'{self.fqn}/points_{n}' for n in self.levels}
        self.clouds = {}
        for n, topic in self.cloud_topics.items():
            self.node.create_subscription(PointCloud2, topic, lambda m, n=n: self.clouds.setdefault(
                (n, m.header.stamp.sec), m), QoSProfile(depth=5))
        self.diag = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, QoSProfile(depth=5))
        self.image_pub = self.node.create_publisher(Image, f'{args.ns.rstrip("/")}/image', qos_profile_sensor_data)
        self.clients = {}

    def spin_until(self, cond, what: str, every=None, period=0.1):
        next_tick = 0.0
        while True:
            v = cond()
            if v:
                return v
            now = time.monotonic()
            if now > self.deadline:
                raise Deadline(what)
            if every is not None and now >= next_tick:
                every()
                next_tick = now + period
            rclpy.spin_once(self.node, timeout_sec=0.02)

    def call(self, srv_type, name: str, req):
        # One client per service: a new one would have to be discovered by the server again.
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.node.create_client(srv_type, f'{self.fqn}/{name}')
        self.spin_until(lambda: client.service_is_ready(), f'service {self.fqn}/{name}')
        fut = client.call_async(req)
        self.spin_until(lambda: fut.done(), f'reply of {name}')
        return fut.result()

    def image(self, sec: int) -> Image:
        w, h = 80, 60
        m = Image()
        m.header.stamp = Time(sec=sec, nanosec=self.args.stamp_nanosec)
        m.header.frame_id = self.args.frame_id
        m.height, m.width, m.encoding, m.is_bigendian, m.step = h, w, 'rgb8', 0, w * 3
        m.data = bytes((i * 13) % 251 for i in range(w * h * 3))
        return m

    def receive_levels(self, sec: int, tag: str):
        img = self.image(sec)
        sent = [0]

        def publish():
            self.image_pub.publish(img)
            sent[0] += 1

        self.spin_until(lambda: all((n, sec) in self.clouds for n in self.levels),
                        f'clouds stamped {sec} ({tag})', every=publish)
        for n in self.levels:
            c = self.clouds[(n, sec)]
            emit(event='cloud', tag=tag, topic=self.cloud_topics[n], stamp=[c.header.stamp.sec, c.header.stamp.nanosec],
                 frame_id=c.header.frame_id, height=c.height, width=c.width, point_step=c.point_step,
                 row_step=c.row_step, data_len=len(c.data), is_dense=c.is_dense,
                 fields=[[f.name, f.offset, f.datatype, f.count] for f in c.fields], images_sent=sent[0])

    def run(self):
        a = self.args
        # ros2 node list
        nodes = self.spin_until(lambda: (lambda l: l if (a.node, self.ns) in l else None)(
            self.node.get_node_names_and_namespaces()), 'node in the graph')
        emit(event='nodes', nodes=[list(x) for x in nodes])

        # ros2 node info: publishers appear once ros_discovery_info names their GIDs.
        want = set(self.cloud_topics.values())

        def pubs():
            p = self.node.get_publisher_names_and_types_by_node(a.node, self.ns)
            return p if want <= {t for t, _ in p} else None
        p = self.spin_until(pubs, 'publishers by node')
        s = self.spin_until(lambda: self.node.get_subscriber_names_and_types_by_node(a.node, self.ns),
                            'subscriptions by node')
        sv = self.spin_until(lambda: (lambda x: x if any(n.endswith('/get_parameters') for n, _ in x) else None)(
            self.node.get_service_names_and_types_by_node(a.node, self.ns)), 'services by node')
        # ros2 topic info -v: every endpoint on the node's topics, with its node and QoS.
        def endpoints(infos):
            return [dict(node=i.node_name, namespace=i.node_namespace, type=i.topic_type,
                         reliability=i.qos_profile.reliability.name, durability=i.qos_profile.durability.name)
                    for i in infos]
        image_topic = f'{a.ns.rstrip("/")}/image'
        info = {t: endpoints(self.node.get_publishers_info_by_topic(t)) for t in sorted(want)}
        info[image_topic] = endpoints(self.node.get_subscriptions_info_by_topic(image_topic))
        emit(event='graph', publishers=[[t, list(ty)] for t, ty in p], subscriptions=[[t, list(ty)] for t, ty in s],
             services=[[t, list(ty)] for t, ty in sv], endpoints=info)

        # ros2 param list / get
        lr = self.call(ListParameters, 'list_parameters', ListParameters.Request())
        emit(event='list_params', names=sorted(lr.result.names))
        gr = self.call(GetParameters, 'get_parameters', GetParameters.Request(names=a.get.split(',')))
        emit(event='get_params', values={n: to_json(v) for n, v in zip(a.get.split(','), gr.values)})

        self.receive_levels(a.stamp_sec, 'initial')

        if a.set_frame_id:
            def param(name, value):
                return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))
            sr = self.call(SetParameters, 'set_parameters', SetParameters.Request(parameters=[param('frame_id', a.set_frame_id)]))
            ro = self.call(SetParameters, 'set_parameters', SetParameters.Request(parameters=[param('checkpoint', '/elsewhere.safetensors')]))
            gr = self.call(GetParameters, 'get_parameters', GetParameters.Request(names=['frame_id', 'checkpoint']))
            emit(event='set_param', frame_id=[sr.results[0].successful, sr.results[0].reason],
                 checkpoint=[ro.results[0].successful, ro.results[0].reason],
                 after={'frame_id': to_json(gr.values[0]), 'checkpoint': to_json(gr.values[1])})
            self.receive_levels(a.stamp_sec + 1, 'after_set')

        # The newest status of the node once it has counted the finest cloud of every image sent.
        frames = 2 if a.set_frame_id else 1

        def diag():
            for d in reversed(self.diag):
                for st in d.status:
                    values = {kv.key: kv.value for kv in st.values}
                    if st.name == a.diagnostic_name and int(values.get(f'points_{self.levels[-1]} published', '0')) >= frames:
                        return st
            return None
        st = self.spin_until(diag, '/diagnostics')
        emit(event='diagnostics', name=st.name, hardware_id=st.hardware_id, level=int.from_bytes(st.level, 'little')
             if isinstance(st.level, bytes) else int(st.level), message=st.message,
             keys=[kv.key for kv in st.values], values={kv.key: kv.value for kv in st.values})
        emit(event='done')


def to_json(v: ParameterValue):
    py = parameter_value_to_python(v)
    if v.type == ParameterType.PARAMETER_NOT_SET:
        return {'type': 'not_set'}
    return {'type': int(v.type), 'value': list(py) if not isinstance(py, (str, int, float, bool)) else py}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--ns', default='', help='node namespace, e.g. /robot1 (empty: root)')
    ap.add_argument('--node', default='densepcr')
    ap.add_argument('--levels', default='1024,4096,16384')
    ap.add_argument('--get', default='frame_id,levels')
    ap.add_argument('--stamp-sec', type=int, default=4321)
    ap.add_argument('--stamp-nanosec', type=int, default=89)
    ap.add_argument('--frame-id', default='rclpy_camera')
    ap.add_argument('--set-frame-id', default='')
    ap.add_argument('--diagnostic-name', default='densepcr: reconstruction')
    ap.add_argument('--timeout', type=float, default=60.0)
    args = ap.parse_args()
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        emit(event='error', what='this peer is rclpy over rmw_fastrtps_cpp (its loopback confinement is a Fast DDS profile)')
        return 2
    os.environ['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    with tempfile.TemporaryDirectory(prefix='densepcr-interop-') as tmp:
        confine_fast_dds_to_loopback(tmp)
        rclpy.init()
        probe = Probe(args)
        try:
            probe.run()
            return 0
        except Deadline as e:
            emit(event='timeout', waiting_for=str(e), nodes=[list(x) for x in probe.node.get_node_names_and_namespaces()],
                 topics=[[t, list(ty)] for t, ty in probe.node.get_topic_names_and_types()],
                 clouds=sorted(map(list, probe.clouds)))
            return 1
        finally:
            probe.node.destroy_node()
            rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
