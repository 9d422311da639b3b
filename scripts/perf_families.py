#!/usr/bin/env python3
"""Where a training iteration's CPU time goes, by op family, from a `perf` recording.

    perf record -F 149 --call-graph dwarf,16384 -o perf.data \
        target/release/examples/wall_clock --size small --iters 8 --warmup 2
    perf script -i perf.data > perf.txt
    python3 scripts/perf_families.py perf.txt            # the table
    python3 scripts/perf_families.py perf.txt --leaves 30 # and the 30 hottest functions

Every sample of the process's threads counts (rayon's workers too), except those whose stack
runs through the physics engine (rapier3d, parry3d: the untimed collection of the replay
before the timed updates). A sample's family is read from its innermost frame (perf shows
inlined functions as frames of their own), then, for a few families, from the frames around
it. The shares are of the samples counted. (Per phase, `wall_clock` times each phase itself;
unwinding from a `perf` sample often stops short of the phase's frame, and rayon's workers
carry no caller, so the stacks do not say it.)
"""
import argparse
import collections
import re
import sys

# (family, pattern on the innermost frame), first match wins
LEAF_FAMILIES = [
    ("matrix products", r"gemm|x\dx\d|packed_v\d|packed_scalar|execute$|_mm256_fmadd|_mm512_fmadd"),
    ("zero fills (memset)", r"memset"),
    ("copies (memcpy)", r"memcpy|memmove"),
    ("attention kernels", r"head_fwd|head_bwd|seq_fwd|seq_bwd|attention"),
    ("activations (ELU, sigmoid, tanh, GELU, exp)", r"^exp$|elu|sigmoid|tanh|gelu|activate|slope|erf"),
    ("GRU cell and prior heads", r"gru|recur|heads|cell"),
    ("LayerNorm and softmax", r"ln_|layer_norm|LayerNorm|softmax|normalise_row"),
    ("logarithms", r"log"),
    ("candle element-wise and reductions", r"candle|binary_map|unary_map|Map1|Map2|reduce|fold_impl"),
    ("Adam", r"adam|Adam|optim"),
    ("allocator", r"malloc|free|_int_|alloc|brk|mmap"),
    ("kernel and scheduler", r"^_raw|finish_task|schedule|futex|page_fault|clear_page|__get_user|syscall|asm_exc"),
]
SKIP = re.compile(r"rapier3d|parry3d")


def frames_of(block):
    lines = block.strip().split("\n")
    out = []
    for line in lines[1:]:
        parts = line.strip().split(None, 1)
        if len(parts) == 2:
            f = re.sub(r"\+0x[0-9a-f]+", "", parts[1])
            out.append(re.sub(r" \(.*\)$", "", f))
    return out


def family(frames):
    leaf = frames[0]
    for name, pat in LEAF_FAMILIES:
        if re.search(pat, leaf):
            return name
    # a leaf of std or core: the first frame of ours names it
    for f in frames[1:8]:
        for name, pat in LEAF_FAMILIES:
            if re.search(pat, f):
                return name
    return "other"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("script", help="the output of `perf script`")
    ap.add_argument("--leaves", type=int, default=0, help="also list this many hottest innermost frames")
    args = ap.parse_args()
    text = open(args.script, errors="replace").read()
    fam = collections.Counter()
    leaves = collections.Counter()
    total = 0
    for block in text.split("\n\n"):
        frames = frames_of(block)
        if not frames or any(SKIP.search(f) for f in frames):
            continue
        total += 1
        f = family(frames)
        fam[f] += 1
        leaves[frames[0][:120]] += 1
    if total == 0:
        sys.exit("no samples outside the physics engine")
    print(f"{total} samples\n")
    print("| op family | share of samples |")
    print("|---|---:|")
    for f, n in fam.most_common():
        print(f"| {f} | {100 * n / total:.1f} % |")
    if args.leaves:
        print()
        for leaf, n in leaves.most_common(args.leaves):
            print(f"{100 * n / total:5.1f} %  {leaf}")


if __name__ == "__main__":
    main()
