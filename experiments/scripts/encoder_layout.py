"""Forward + backward time of the policies' shallow encoder (400 images, 64 x 64, one torch
thread) with NCHW against channels-last weights, GroupNorm on and off; best of 3, the two
layouts alternated twice. ``python experiments/scripts/encoder_layout.py``
(docs/notes/2026-12-21-fair-retrain.md)."""

from __future__ import annotations

import time

import torch

from learned.encoder import Encoder, EncoderConfig


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    x = torch.rand(400, 3, 64, 64)
    for norm in ("group", "none"):
        enc = Encoder(EncoderConfig(kind="shallow", resolution=64, norm=norm))
        for fmt in ("nchw", "channels-last", "nchw", "channels-last"):
            mf = torch.channels_last if fmt == "channels-last" else torch.contiguous_format
            e = enc.to(memory_format=mf)
            ts = []
            for _ in range(3):
                t0 = time.perf_counter()
                e(x).sum().backward()
                ts.append(time.perf_counter() - t0)
            print(f"norm {norm:5s} {fmt:13s} {min(ts):.3f} s", flush=True)
        with torch.no_grad():
            a = enc.to(memory_format=torch.contiguous_format)(x)
            b = enc.to(memory_format=torch.channels_last)(x)
        print(f"norm {norm}: largest output difference {(a - b).abs().max().item():.2e}")


if __name__ == "__main__":
    main()
