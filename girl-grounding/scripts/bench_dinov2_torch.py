"""PyTorch/transformers baseline for `cargo bench -p girl-grounding`.

Times `Dinov2Model` (random weights, the ViT-B/14 config of facebook/dinov2-base) forward
passes on batches of already-normalised pixel tensors, under torch.no_grad(), eval mode, with
as many threads as the machine has cores, and prints one JSON line per size:
    {"size": 224, "batch": 50, "images_per_s": ..., "seconds_per_batch": ...}

    python bench_dinov2_torch.py --batch 50 --sizes 224,70 --reps 3
"""

import argparse
import json
import os
import time

import torch
from transformers import Dinov2Config, Dinov2Model


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=50)
    ap.add_argument("--sizes", default="224,70")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(os.cpu_count())
    torch.manual_seed(0)
    cfg = Dinov2Config(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, mlp_ratio=4,
                       patch_size=14, image_size=518)
    model = Dinov2Model(cfg).eval()
    for size in [int(s) for s in args.sizes.split(",")]:
        x = torch.randn(args.batch, 3, size, size)
        with torch.no_grad():
            model(pixel_values=x)  # warm-up
            t0 = time.perf_counter()
            for _ in range(args.reps):
                out = model(pixel_values=x).pooler_output
            dt = (time.perf_counter() - t0) / args.reps
        assert out.shape == (args.batch, 768)
        print(json.dumps({"size": size, "batch": args.batch, "images_per_s": args.batch / dt,
                          "seconds_per_batch": dt, "torch": torch.__version__,
                          "threads": torch.get_num_threads()}), flush=True)


if __name__ == "__main__":
    main()
