"""Runs the rclpy example of docs/node.md ("Driving the node from rclpy or Cyclone DDS") as it is
written there, against a running densepcr node, and reports what it printed as JSON lines.

    python tests/py/readme_rclpy.py docs/node.md [--timeout S]

The example loops until rclpy shuts down; this runner watches what it prints and shuts rclpy
down after the first 16384-point cloud (so the example ends by itself), or fails at the
timeout. Fast DDS is confined to loopback exactly as in interop_rclpy.py.
"""

import argparse
import builtins
import os
import re
import sys
import tempfile
import threading

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import json  # noqa: E402

from interop_rclpy import confine_fast_dds_to_loopback  # noqa: E402

REAL_PRINT = builtins.print


def emit(**kv) -> None:
    # The real print: the example's own `print` is watched below.
    REAL_PRINT(json.dumps(kv), flush=True)


def readme_example(path: str) -> str:
    text = open(path, encoding="utf-8").read()
    section = text.split("### Driving the node from rclpy or Cyclone DDS", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    if not m:
        raise SystemExit("no python block in the rclpy section of " + path)
    return m.group(1)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("readme")
    ap.add_argument("--timeout", type=float, default=90.0)
    args = ap.parse_args()
    code = readme_example(args.readme)
    os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    with tempfile.TemporaryDirectory(prefix="densepcr-readme-") as tmp:
        confine_fast_dds_to_loopback(tmp)
        import rclpy

        printed = []

        def watching_print(*a, **kw):
            printed.append(" ".join(map(str, a)))
            emit(event="printed", line=printed[-1])
            if len(a) >= 3 and a[1] == 16384 and a[2] == "points":
                rclpy.try_shutdown()

        timer = threading.Timer(args.timeout, lambda: (emit(event="timeout"), rclpy.try_shutdown()))
        timer.start()
        builtins.print = watching_print
        try:
            exec(compile(code, "README.md (rclpy example)", "exec"), {"__name__": "__readme__"})
        finally:
            builtins.print = REAL_PRINT
            timer.cancel()
            rclpy.try_shutdown()
        got = [p for p in printed if p.endswith("16384 points")]
        emit(event="done", clouds=len(got), first=got[0] if got else None)
        return 0 if got else 1


if __name__ == "__main__":
    sys.exit(main())
