"""Seed inputs for every fuzz target, from the project's golden fixtures, its sample bag, the
rosbags-written bag and small images made here with Pillow (independent of our encoder).

    python fuzz/seeds.py OUT_DIR        # writes OUT_DIR/<target>/seed-*

Run by scripts/fuzz (with the rerun venv's Python, which has Pillow) before the first run;
the committed corpora in fuzz/corpus/ are these seeds grown by the fuzzer and minimised.
"""

import io
import struct
import sys
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
CDR = ROOT / "msgs/tests/fixtures/cdr"


def write(out: Path, target: str, name: str, data: bytes) -> None:
    d = out / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


def roi(x: int, y: int, w: int, h: int) -> bytes:
    return b"\x01" + struct.pack("<4I", x, y, w, h)


def images() -> dict:
    """Small encoded images in the shapes cameras send: under the targets' 65,536-pixel limit."""
    rgb = Image.new("RGB", (40, 30))
    for x in range(40):
        for y in range(30):
            rgb.putpixel((x, y), (x * 6, y * 8, (x * y) % 256))
    out = {}

    def save(name, img, fmt, **kw):
        b = io.BytesIO()
        img.save(b, fmt, **kw)
        out[name] = b.getvalue()

    save("baseline.jpg", rgb, "JPEG", quality=80)
    save("progressive.jpg", rgb, "JPEG", quality=60, progressive=True)
    save("gray.jpg", rgb.convert("L"), "JPEG")
    save("subsampled.jpg", rgb.resize((17, 9)), "JPEG", subsampling=2)
    save("rgb.png", rgb, "PNG")
    save("rgba.png", rgb.convert("RGBA"), "PNG")
    save("palette.png", rgb.convert("P"), "PNG")
    save("gray16.png", rgb.convert("I;16"), "PNG")
    save("interlaced.png", rgb.resize((9, 7)), "PNG", interlace=1)
    return out


def main(out: Path) -> None:
    fixtures = {p.stem: p.read_bytes() for p in CDR.glob("*.cdr")}
    for stem, data in fixtures.items():
        if stem.startswith("image"):
            write(out, "cdr_image", stem, data)
            write(out, "image_raw", stem, b"\x00" + data)
            write(out, "image_raw", stem + "-roi", roi(1, 0, 3, 5) + data)
        if stem.startswith("compressed"):
            write(out, "cdr_compressed_image", stem, data)
        if stem.startswith("pointcloud2") and len(data) < 4096:
            write(out, "cdr_pointcloud2", stem, data)
        if stem.startswith("detection2d_array"):
            write(out, "cdr_detections", stem, b"\x00" + data)
        if stem.startswith("detection3d_array"):
            write(out, "cdr_detections", stem, b"\x01" + data)
    # The 16384-point cloud, cut to its first points: a real layout with the fuzzer's sizes.
    big = fixtures["pointcloud2_16384"]
    write(out, "cdr_pointcloud2", "16384-head", big[:2048])

    for i, (name, data) in enumerate(sorted(images().items())):
        fmt = 0 if name.endswith(".jpg") else 1
        write(out, "image_compressed", name, b"\x00" + bytes([fmt]) + data)
        write(out, "image_compressed", name + "-roi", roi(5, 2, 60, 10) + bytes([2 + i % 3]) + data)
        write(out, "cdr_compressed_image", name, cdr_compressed(name.split(".")[1], data))

    for i, line in enumerate(
        [
            ["--ros-args", "-r", "__node:=cam", "-r", "__ns:=/robot", "-p", "levels:=[0, 2]"],
            ["--ros-args", "--log-level", "densepcr:=debug", "--log-level", "warn", "--enclave", "/e"],
            ["-v", "--ros-args", "-r", "image:=/camera/image_raw", "-p", "lazy:=true", "--", "rest"],
            ["--ros-args", "-r", "densepcr:~/points:=pts", "-e", "/a/b", "--disable-rosout-logs"],
            ["--ros-args", "-p", "crop_roi:=[10, 20, 100, 120]", "-p", "frame_id:='obj'", "--log-file-name", "x"],
            ["--ros-args", "--remap", "__node:=a", "--param", "max_pixels:=1000", "--enable-stdout-logs"],
        ]
    ):
        write(out, "ros_args", f"line{i}", "\0".join(line).encode())

    yamls = [
        "densepcr:\n  ros__parameters:\n    levels: [0, 1, 2]\n    lazy: false\n    rate_limit: 5.0\n",
        "/**:\n  ros__parameters:\n    frame_id: camera\n    crop_roi: [1, 2, 3, 4]\n",
        "/ns/densepcr:\n  ros__parameters:\n    nested:\n      a: 1\n      b: [true, false]\n    s: ['x', 'y']\n",
        "/*:\n  ros__parameters:\n    max_pixels: 4000000\n    checkpoint: ''\n    d: 1.5e3\n",
        "densepcr:\n  ros__parameters: {image_reliability: reliable, transport: iceoryx2}\n",
    ]
    for i, y in enumerate(yamls):
        write(out, "params_yaml", f"yaml{i}", y.encode())

    bags = {
        "rosbags": (ROOT / "bags/tests/fixtures/rosbags_bag/rosbags_bag.mcap").read_bytes(),
        "sample-head": (ROOT / "bags/samples/sample.mcap").read_bytes()[:60000],
    }
    for name, data in bags.items():
        for target in ("bag_read", "bag_recover"):
            write(out, target, name, data)
            write(out, target, name + "-cut", data[: len(data) * 2 // 3])


def cdr_compressed(fmt: str, data: bytes) -> bytes:
    """A CompressedImage in little-endian CDR, as the fixtures' generator lays it out."""

    def string(s: bytes, at: int) -> bytes:
        pad = (-at) % 4
        return b"\0" * pad + struct.pack("<I", len(s) + 1) + s + b"\0"

    body = struct.pack("<iI", 5, 6)
    body += string(b"camera", len(body))
    body += string(fmt.encode(), len(body))
    pad = (-len(body)) % 4
    body += b"\0" * pad + struct.pack("<I", len(data)) + data
    return b"\x00\x01\x00\x00" + body


if __name__ == "__main__":
    main(Path(sys.argv[1]))
