"""Batch-1 latency of the PyTorch peer's pyramid parts, and nothing else (a quick side-by-side
partner for `cargo bench -p densepcr-model --bench net -- latency`; the full
`densepcr_ref.py --bench` also times B=8 and the metrics, ≈ 10 min on 2 cores).

    python scripts/torch_latency.py [--reps 30] [--threads 2]

Same models, inputs and timer as `densepcr_ref.py --bench` (imported from ../shared/torch_ref).
"""
import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "shared", "torch_ref"))
import torch  # noqa: E402
from densepcr_ref import DensePCR, fake_shape_points  # noqa: E402


def median_ms(fn, reps):
    for _ in range(2):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = DensePCR().eval()
    with torch.inference_mode():
        img = torch.rand(1, 3, 128, 128) * 255
        z = model.encoder(img)
        p1, p2 = fake_shape_points(1, 1024), fake_shape_points(1, 4096, 1)
        parts = {
            "encoder": lambda: model.encoder(img),
            "decoder": lambda: model.decoder(z),
            "dense 1024->4096": lambda: model.dense1(p1),
            "dense 4096->16384": lambda: model.dense2(p2),
        }
        res = {k: median_ms(f, args.reps) for k, f in parts.items()}
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, B=1, median of {args.reps}")
    for k, v in res.items():
        print(f"| {k} | {v:.2f} |")
    print(f"| sum of parts | {sum(res.values()):.2f} |")


if __name__ == "__main__":
    main()
