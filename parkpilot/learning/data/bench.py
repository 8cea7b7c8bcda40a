"""Speed of the data path: indexing recordings and random access to samples.

    python -m parkpilot.learning.data.bench recordings/expert --cache-dir /tmp/bench-cache --samples 1000

Prints the figures and, as the last line, one JSON object: index wall time and time per file (run with
a fresh --cache-dir to measure indexing; a current cache is only loaded), and samples/s of
dataset[i] for random i through a DataLoader with 0 and 1 worker processes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np


def random_access_rate(ds, samples: int, workers: int, batch_size: int = 16, seed: int = 0) -> float:
    """Samples per second of random-frame access through a DataLoader."""
    import torch

    from parkpilot.learning.data.dataset import collate
    order = np.random.default_rng(seed).integers(0, len(ds), samples).tolist()
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, sampler=order, collate_fn=collate,
                                         num_workers=workers)
    t0 = time.perf_counter()
    n = sum(len(b["answer"]) for b in loader)
    return n / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+")
    p.add_argument("--cache-dir", default=None, help="cache folder (default: beside each recording)")
    p.add_argument("--fresh", action="store_true", help="delete --cache-dir first (measures indexing)")
    p.add_argument("--workers", type=int, default=None, help="indexing processes (default: all cores)")
    p.add_argument("--samples", type=int, default=500)
    args = p.parse_args(argv)

    import torch
    torch.set_num_threads(1)
    from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
    if args.fresh:
        if not args.cache_dir:
            p.error("--fresh needs --cache-dir (it deletes that folder)")
        cache = Path(args.cache_dir)
        if cache.exists():
            foreign = [f for f in cache.iterdir() if not f.name.endswith((".json", ".npz", ".jpg.bin", ".tmp"))]
            if foreign:
                p.error(f"{cache} holds files that are not a dataset cache ({foreign[0].name}); not deleting it")
            shutil.rmtree(cache)
    t0 = time.perf_counter()
    ds = ParkingDataset(args.paths, DatasetConfig(), split="all", cache_dir=args.cache_dir,
                        workers=args.workers, progress=True)
    build_s = time.perf_counter() - t0
    st = ds.index_stats
    result = {"files": st.files, "indexed": st.indexed, "cached": st.cached, "frames": len(ds),
              "build_s": round(build_s, 2),
              "index_wall_s_per_file": round(st.wall_s / st.files, 4) if st.indexed == st.files else None,
              "index_worker_s_per_file": st.index_s_per_file,
              "index_worker_cpu_s_per_file": st.index_cpu_s_per_file}
    # one warm-up pass opens the blobs (page cache) so both worker counts see the same disk state
    random_access_rate(ds, min(args.samples, 64), 0)
    for w in (0, 1):
        result[f"samples_per_s_workers{w}"] = round(random_access_rate(ds, args.samples, w), 1)
    result["label_noise_l2_m"] = round(ds.label_noise_l2(), 4)
    for k, v in result.items():
        print(f"{k:28s} {v}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
