"""Reads a run's replay chunks by hand (numpy only, no safetensors package): the layout
`src/replay` writes, `RUN/replay/task-N/chunk-*.safetensors` then the newest `tail-*`."""
import glob
import json
import struct

import numpy as np

DTYPES = {"F32": np.float32, "U8": np.uint8, "U32": np.uint32, "F16": np.float16}


def read(path):
    """A chunk's GIRL metadata (`first_row`, checksums) and its tensors by name."""
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = json.loads(header.get("__metadata__", {}).get("girl", "{}"))
    out = {}
    for key, v in header.items():
        if key == "__metadata__":
            continue
        s, e = v["data_offsets"]
        out[key] = np.frombuffer(raw[8 + n + s : 8 + n + e], dtype=DTYPES[v["dtype"]]).reshape(v["shape"])
    return meta, out


def files(run, task=0):
    """The task's chunk files in row order: every full chunk, then the newest tail."""
    chunks = sorted(glob.glob(f"{run}/replay/task-{task}/chunk-*.safetensors"))
    return chunks + sorted(glob.glob(f"{run}/replay/task-{task}/tail-*.safetensors"))[-1:]
