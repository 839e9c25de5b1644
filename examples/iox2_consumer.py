#!/usr/bin/env python3
"""Read densepcr's point clouds over iceoryx2 shared memory, with iceoryx2's own binding only.

    python -m venv venv && venv/bin/pip install -r examples/requirements-iox2.txt
    venv/bin/python examples/iox2_consumer.py            # while `densepcr node` runs
    venv/bin/python examples/iox2_consumer.py --count 1 --json

The layout (DESIGN.md, "ROS 2 interface"): one publish-subscribe service per pyramid level,
`<prefix>/points_<count>`; payload a slice of f32, x y z interleaved (3 x point_count values);
user header `densepcr::CloudHeader` (160 bytes, below). The points are read in place from shared
memory (numpy users: `numpy.frombuffer(view, numpy.float32).reshape(-1, 3)` on the same view).
"""

import argparse
import ctypes
import json
import struct
import sys
import time
import zlib

import iceoryx2 as iox2

FRAME_ID_CAPACITY = 128


class CloudHeader(ctypes.Structure):
    """The user header of every cloud sample; `#[repr(C)]` on the Rust side."""

    _fields_ = [
        ("stamp_sec", ctypes.c_int32),
        ("stamp_nanosec", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("level", ctypes.c_uint32),
        ("point_count", ctypes.c_uint32),
        ("frame_id_len", ctypes.c_uint32),
        ("frame_id", ctypes.c_uint8 * FRAME_ID_CAPACITY),
        # input:=detections: one sample per object, its index in the Detection2DArray and the
        # frame's object count (0 and 0 in the centre and roi modes).
        ("object_index", ctypes.c_uint16),
        ("object_count", ctypes.c_uint16),
    ]

    @staticmethod
    def type_name() -> str:
        """The name both sides register; without it the service types do not match."""
        return "densepcr::CloudHeader"

    def frame_id_str(self) -> str:
        n = min(self.frame_id_len, FRAME_ID_CAPACITY)
        return bytes(self.frame_id[:n]).decode("utf-8", errors="replace")


assert ctypes.sizeof(CloudHeader) == 160 and ctypes.alignment(CloudHeader) == 8


def cloud_bytes(sample, header: CloudHeader) -> memoryview:
    """The payload as bytes, in place.

    The 0.10 binding's `len()` of a float slice reports bytes (12 x point_count), not elements;
    accept either so that a binding that fixes it keeps working."""
    payload = sample.payload()
    n_bytes = 12 * header.point_count
    if payload.len() not in (n_bytes, 3 * header.point_count):
        raise ValueError(
            f"payload has {payload.len()} units for {header.point_count} points"
        )
    return memoryview((ctypes.c_uint8 * n_bytes).from_address(payload.as_ptr()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prefix", default="densepcr", help="service-name prefix (default densepcr)")
    ap.add_argument(
        "--levels",
        default="1024,4096,16384",
        help="point counts of the levels to read (default 1024,4096,16384)",
    )
    ap.add_argument("--count", type=int, default=0, help="exit after N clouds on every level")
    ap.add_argument("--timeout", type=float, default=0.0, help="exit 1 after SECS without all clouds")
    ap.add_argument("--json", action="store_true", help="one JSON line per cloud")
    args = ap.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    subscribers = []
    for count in (int(c) for c in args.levels.split(",")):
        name = f"{args.prefix}/points_{count}"
        # Either side may create the service: start this before or after the node.
        service = (
            node.service_builder(iox2.ServiceName.new(name))
            .publish_subscribe(iox2.Slice[ctypes.c_float])
            .user_header(CloudHeader)
            .open_or_create()
        )
        subscribers.append((name, service, service.subscriber_builder().create()))
    if not args.json:
        print("listening on", ", ".join(n for n, _, _ in subscribers), flush=True)

    received = {name: 0 for name, _, _ in subscribers}
    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    try:
        while True:
            node.wait(iox2.Duration.from_millis(1))
            for name, _, subscriber in subscribers:
                while (sample := subscriber.receive()) is not None:
                    h = sample.user_header().contents
                    data = cloud_bytes(sample, h)
                    first = list(struct.unpack_from("<3f", data, 0)) if h.point_count else None
                    line = {
                        "service": name,
                        "level": h.level,
                        "point_count": h.point_count,
                        "sequence": h.sequence,
                        "stamp": {"sec": h.stamp_sec, "nanosec": h.stamp_nanosec},
                        "frame_id": h.frame_id_str(),
                        "first_point": first,
                        # CRC-32 (zlib's) of the little-endian f32 bytes: proves every float.
                        "crc32": zlib.crc32(data),
                    }
                    del data
                    # Hands the sample back now; the publisher preallocates only a few per reader.
                    sample.delete()
                    received[name] += 1
                    if args.json:
                        print(json.dumps(line), flush=True)
                    else:
                        print(
                            f"{name}: level {line['level']} seq {line['sequence']} "
                            f"{line['point_count']} points stamp {h.stamp_sec}.{h.stamp_nanosec:09d} "
                            f"frame '{line['frame_id']}' first {first}",
                            flush=True,
                        )
            if args.count and all(n >= args.count for n in received.values()):
                return 0
            if deadline is not None and time.monotonic() > deadline:
                print(f"timeout; received {received}", file=sys.stderr)
                return 1
    except iox2.NodeWaitFailure:  # Ctrl-C
        return 0


if __name__ == "__main__":
    sys.exit(main())
