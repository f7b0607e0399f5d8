"""Forward + backward time of the policies' shallow encoder (400 images, 64 x 64, GroupNorm,
channels-last weights, one torch thread) in float32 against bfloat16 autocast, best of 3, the
two alternated twice, and the relative difference of the features.
``python experiments/scripts/encoder_bf16.py`` (docs/notes/2026-12-21-fair-retrain.md)."""

from __future__ import annotations

import time

import torch

from learned.encoder import Encoder, EncoderConfig


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    x = torch.rand(400, 3, 64, 64)
    enc = Encoder(EncoderConfig(kind="shallow", resolution=64, norm="group"))
    enc = enc.to(memory_format=torch.channels_last)
    for mode in ("float32", "bfloat16", "float32", "bfloat16"):
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=mode == "bfloat16"):
                y = enc(x)
            y.float().sum().backward()
            ts.append(time.perf_counter() - t0)
        print(f"{mode:8s} {min(ts):.3f} s", flush=True)
    with torch.no_grad():
        a = enc(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            b = enc(x).float()
    print(f"relative feature difference {((a - b).norm() / a.norm()).item():.2e}")


if __name__ == "__main__":
    main()
