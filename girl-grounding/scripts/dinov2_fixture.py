"""Golden fixtures for girl-grounding's DINOv2 (tests/dinov2_golden.rs).

Builds tiny random-initialised `transformers.Dinov2Model`s, saves them in the Hugging Face
layout (model.safetensors + config.json), writes two PNG inputs whose sides are multiples of 14
(so no resizing is involved) but whose patch grids differ from the checkpoint's 4x4 grid (so
the bicubic position-embedding interpolation is exercised, non-square and upsampling), and the
reference CLS embeddings (`pooler_output`) for each model and image.

    /work/main/.venv-torch/bin/python girl-grounding/scripts/dinov2_fixture.py

Pins: scripts/requirements.txt. Output: girl-grounding/tests/fixtures/ (~0.4 MB).
"""

import json
import os

import numpy as np
import torch
from PIL import Image
from transformers import Dinov2Config, Dinov2Model

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "tests", "fixtures")
MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)

MODELS = {
    "dinov2_tiny": dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=4, mlp_ratio=4,
                        patch_size=14, image_size=56, layerscale_value=0.7),
    "dinov2_tiny_swiglu": dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=4,
                               patch_size=14, image_size=56, use_swiglu_ffn=True, qkv_bias=False,
                               layerscale_value=0.3),
}
IMAGES = {"image_a.png": (42, 70), "image_b.png": (84, 84), "image_c.png": (56, 56)}


def make_image(h, w, seed):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([np.sin(xx / 5.0 + c) * np.cos(yy / 7.0 - c) for c in range(3)], axis=-1)
    img = 127.5 + 90.0 * base + rng.normal(0, 20, size=(h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def pixel_values(img):
    x = img.astype(np.float32) / 255.0
    x = (x - MEAN) / STD
    return torch.from_numpy(x.transpose(2, 0, 1)[None].copy())


def main():
    os.makedirs(OUT, exist_ok=True)
    torch.manual_seed(0)
    images = {}
    for i, (name, (h, w)) in enumerate(IMAGES.items()):
        img = make_image(h, w, i)
        Image.fromarray(img).save(os.path.join(OUT, name))
        images[name] = np.asarray(Image.open(os.path.join(OUT, name)).convert("RGB"))
    reference = {"torch": torch.__version__, "transformers": __import__("transformers").__version__, "models": {}}
    for mname, kw in MODELS.items():
        model = Dinov2Model(Dinov2Config(**kw)).eval()
        with torch.no_grad():  # perturb every tensor so that biases, norms and scales are all exercised
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.05)
        model.save_pretrained(os.path.join(OUT, mname))
        outs = {}
        for name, img in images.items():
            with torch.no_grad():
                out = model(pixel_values=pixel_values(img))
            outs[name] = out.pooler_output[0].double().tolist()
        reference["models"][mname] = outs
    with open(os.path.join(OUT, "dinov2_reference.json"), "w") as f:
        json.dump(reference, f, indent=1)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
