"""Cache build at Open X-Embodiment scale: throughput and peak memory at 1 M, 10 M, 100 M frames.

Writes synthetic LeRobot v3.0 datasets (7-D float32 actions, gripper last; ~230 frames per
episode; 2,000 episodes per parquet file) once under ``--data`` (reused by later runs), then
builds each cache (7 ratios, preset ``full``, streaming) in a fresh process and prints the
frames per second end to end (reading, fingerprint, scoring, pruning, writing, checksums)
and the process's peak resident memory, so the growth of cost with size is visible.

    python benchmarks/bench_scale.py [--sizes 1e6,1e7,1e8] [--data /tmp/frameskip-scale]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

EPISODES_PER_FILE = 2000
RATIOS = "0.1,0.2,0.3,0.4,0.5,0.6,1.0"


def write_dataset(root: Path, n_frames: int) -> Path:
    """A LeRobot v3.0 dataset of about ``n_frames`` frames, written file by file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from frameskip.testing import make_set
    from frameskip.testing.datasets import _features, _list_array, _write_tasks_parquet

    if (root / "meta" / "info.json").is_file():
        return root
    tmp = root.with_name(root.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    n_eps = max(1, round(n_frames / 230))
    lengths_all, index = [], 0
    for f, first in enumerate(range(0, n_eps, EPISODES_PER_FILE)):
        count = min(EPISODES_PER_FILE, n_eps - first)
        data = make_set(count, min_len=60, max_len=400, seed=f)
        lengths = data.lengths
        n = int(lengths.sum())
        ep = np.repeat(np.arange(first, first + count, dtype=np.int64), lengths)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        frame = np.arange(n, dtype=np.int64) - np.repeat(starts, lengths)
        table = pa.table(
            {
                "action": _list_array(data.actions.astype(np.float32), "fixed"),
                "timestamp": pa.array((frame / 10.0).astype(np.float32)),
                "frame_index": pa.array(frame),
                "episode_index": pa.array(ep),
                "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
                "task_index": pa.array(np.zeros(n, dtype=np.int64)),
            }
        )
        path = tmp / f"data/chunk-{f // 1000:03d}/file-{f % 1000:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        lengths_all.append(lengths)
        index += n
    lengths = np.concatenate(lengths_all)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    file_no = np.arange(n_eps) // EPISODES_PER_FILE
    meta = pa.table(
        {
            "episode_index": pa.array(np.arange(n_eps, dtype=np.int64)),
            "tasks": pa.array([["pick and place"]] * n_eps, type=pa.list_(pa.string())),
            "length": pa.array(lengths),
            "data/chunk_index": pa.array(file_no // 1000),
            "data/file_index": pa.array(file_no % 1000),
            "dataset_from_index": pa.array(starts.astype(np.int64)),
            "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
            "meta/episodes/chunk_index": pa.array(np.zeros(n_eps, dtype=np.int64)),
            "meta/episodes/file_index": pa.array(np.zeros(n_eps, dtype=np.int64)),
        }
    )
    meta_path = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    meta_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(meta, meta_path)
    _write_tasks_parquet(tmp / "meta" / "tasks.parquet", ["pick and place"])
    info = {
        "codebase_version": "v3.0",
        "fps": 10,
        "features": _features(7, None, ("x", "y", "z", "roll", "pitch", "yaw", "gripper")),
        "total_episodes": n_eps,
        "total_frames": int(lengths.sum()),
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "splits": {"train": f"0:{n_eps}"},
    }
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    tmp.rename(root)
    return root


BUILD = """
import json, resource, sys, time
from frameskip.cache import Cache
start = time.perf_counter()
cache = Cache.build(sys.argv[1], ratios=[float(r) for r in sys.argv[3].split(",")],
                    out=sys.argv[2], force=True)
total = time.perf_counter() - start
start = time.perf_counter()
Cache.load(sys.argv[2], verify="headers")
load = time.perf_counter() - start
t = cache.timings
print(json.dumps({"frames": cache.num_frames, "episodes": cache.num_episodes, "total": total,
                  "read": t.read, "score": t.score, "write": t.write, "load_headers": load,
                  "peak_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e6,1e7,1e8")
    parser.add_argument("--data", type=Path, default=Path("/tmp/frameskip-scale"))
    args = parser.parse_args()
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    args.data.mkdir(parents=True, exist_ok=True)
    rows = []
    for size in sizes:
        start = time.perf_counter()
        root = write_dataset(args.data / f"ds-{size}", size)
        written = time.perf_counter() - start
        out = args.data / f"cache-{size}"
        run = subprocess.run(
            [sys.executable, "-c", BUILD, str(root), str(out), RATIOS],
            capture_output=True,
            text=True,
            check=True,
        )
        row = json.loads(run.stdout.strip().splitlines()[-1])
        row["dataset_s"] = written
        rows.append(row)
        print(
            f"{row['frames']:>12,} frames ({row['episodes']:,} episodes): build "
            f"{row['total']:7.1f} s = {row['frames'] / row['total'] / 1e6:5.2f} M frames/s "
            f"(read {row['read']:.1f} s, score+prune {row['score']:.1f} s, write "
            f"{row['write']:.1f} s), peak RSS {row['peak_rss_kib'] / 2**20:5.2f} GiB, "
            f"load {row['load_headers'] * 1000:.1f} ms",
            flush=True,
        )
    if len(rows) > 1:
        a, b = rows[0], rows[-1]
        print(
            f"{b['frames'] / a['frames']:.0f}x the frames: "
            f"{b['total'] / a['total']:.1f}x the time, "
            f"{b['peak_rss_kib'] / a['peak_rss_kib']:.2f}x the peak memory"
        )


if __name__ == "__main__":
    main()
