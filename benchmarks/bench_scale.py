"""Cache build at Open X-Embodiment scale: throughput and peak memory, for two file layouts.

Writes synthetic LeRobot v3.0 datasets (7-D float32 actions, gripper last; ~230 frames per
episode) once under ``--data`` (reused by later runs) in two layouts:

* ``files``: 2,000 episodes per data file, each file one row group (``--sizes``);
* ``one-file``: every episode in ONE data file, one row group per episode, as LeRobot's
  own recorder writes (``--one-file``).

Then builds each cache (7 ratios, preset ``full``, streaming) in a fresh process and prints
the frames per second end to end (reading, fingerprint, scoring, pruning, writing,
checksums) and the process's peak resident memory, with the targets: >= 2 M frames/s,
peak RSS <= 1 GiB for 8 M frames in one file and <= 1.5 GiB at 100 M frames. Data file f
repeats the trajectories of file f mod 16 under fresh episode ids, so writing 100 M frames
takes minutes, not tens of minutes.

    python benchmarks/bench_scale.py [--sizes 1e6,1e7,1e8] [--one-file 8e6]
                                     [--data /tmp/frameskip-scale] [--chunk-frames N]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

EPISODES_PER_FILE = 2000
DISTINCT_BLOCKS = 16
RATIOS = "0.1,0.2,0.3,0.4,0.5,0.6,1.0"
GIB = 2**30


def _block(b: int):
    """Trajectories of block ``b`` (2,000 episodes, seeded by ``b mod DISTINCT_BLOCKS``)."""
    from frameskip.testing import make_set

    return make_set(EPISODES_PER_FILE, min_len=60, max_len=400, seed=b % DISTINCT_BLOCKS)


def write_dataset(root: Path, n_frames: int, layout: str) -> Path:
    """A LeRobot v3.0 dataset of about ``n_frames`` frames in ``layout`` (see the module)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from frameskip.testing.datasets import _features, _list_array, _write_tasks_parquet

    if (root / "meta" / "info.json").is_file():
        return root
    tmp = root.with_name(root.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    n_eps = max(1, round(n_frames / 230))
    blocks: dict[int, object] = {}
    lengths_all, index, writer = [], 0, None
    for b, first in enumerate(range(0, n_eps, EPISODES_PER_FILE)):
        count = min(EPISODES_PER_FILE, n_eps - first)
        if b % DISTINCT_BLOCKS not in blocks:
            blocks[b % DISTINCT_BLOCKS] = _block(b)
        data = blocks[b % DISTINCT_BLOCKS]
        lengths = data.lengths[:count]
        n = int(lengths.sum())
        ep = np.repeat(np.arange(first, first + count, dtype=np.int64), lengths)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        frame = np.arange(n, dtype=np.int64) - np.repeat(starts, lengths)
        table = pa.table(
            {
                "action": _list_array(data.actions[:n].astype(np.float32), "fixed"),
                "timestamp": pa.array((frame / 10.0).astype(np.float32)),
                "frame_index": pa.array(frame),
                "episode_index": pa.array(ep),
                "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
                "task_index": pa.array(np.zeros(n, dtype=np.int64)),
            }
        )
        if layout == "files":
            path = tmp / f"data/chunk-{b // 1000:03d}/file-{b % 1000:03d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
        else:  # one file, one row group per episode (LeRobot's ParquetWriter, snappy)
            if writer is None:
                path = tmp / "data/chunk-000/file-000.parquet"
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, table.schema, compression="snappy")
            for a, m in zip(starts.tolist(), lengths.tolist(), strict=True):
                writer.write_table(table.slice(a, m))
        lengths_all.append(lengths)
        index += n
    if writer is not None:
        writer.close()
    lengths = np.concatenate(lengths_all)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    file_no = np.arange(n_eps) // EPISODES_PER_FILE if layout == "files" else np.zeros(n_eps, int)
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
kwargs = {} if sys.argv[4] == "default" else {"chunk_frames": int(sys.argv[4])}
start = time.perf_counter()
cache = Cache.build(sys.argv[1], ratios=[float(r) for r in sys.argv[3].split(",")],
                    out=sys.argv[2], force=True, **kwargs)
total = time.perf_counter() - start
start = time.perf_counter()
Cache.load(sys.argv[2], verify="headers")
load = time.perf_counter() - start
t, usage = cache.timings, resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"frames": cache.num_frames, "episodes": cache.num_episodes, "total": total,
                  "read": t.read, "score": t.score, "write": t.write, "load_headers": load,
                  "cpu": usage.ru_utime + usage.ru_stime, "peak_rss_kib": usage.ru_maxrss}))
"""


def build(root: Path, out: Path, chunk_frames: str) -> dict:
    """Build the cache of ``root`` into ``out`` in a fresh process; its measurements."""
    run = subprocess.run(
        [sys.executable, "-c", BUILD, str(root), str(out), RATIOS, chunk_frames],
        capture_output=True,
        text=True,
    )
    if run.returncode:
        raise SystemExit(f"the build of {root} failed:\n{run.stderr}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _sizes(text: str) -> list[int]:
    return [int(float(s)) for s in text.split(",") if s.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e6,1e7,1e8", help="frames, layout 'files'")
    parser.add_argument("--one-file", default="8e6", help="frames, layout 'one-file'")
    parser.add_argument("--data", type=Path, default=Path("/tmp/frameskip-scale"))
    parser.add_argument("--chunk-frames", default="default", help="Cache.build's chunk_frames")
    args = parser.parse_args()
    runs = [("files", n) for n in _sizes(args.sizes)]
    runs += [("one-file", n) for n in _sizes(args.one_file)]
    args.data.mkdir(parents=True, exist_ok=True)
    rows = []
    for layout, size in runs:
        name = f"ds-{size}" if layout == "files" else f"ds-{size}-one-file"
        root = write_dataset(args.data / name, size, layout)
        row = build(root, args.data / f"cache-{name[3:]}", args.chunk_frames)
        row.update(layout=layout, files=len(list((root / "data").glob("*/*.parquet"))))
        rows.append(row)
        print(
            f"{layout:>8} {row['frames']:>12,} frames ({row['episodes']:,} episodes, "
            f"{row['files']} data files): build {row['total']:6.1f} s = "
            f"{row['frames'] / row['total'] / 1e6:5.2f} M frames/s (read {row['read']:.1f} s, "
            f"score+prune {row['score']:.1f} s, write {row['write']:.1f} s; CPU "
            f"{row['cpu']:.1f} s), peak RSS {row['peak_rss_kib'] * 1024 / GIB:5.2f} GiB, "
            f"load {row['load_headers'] * 1e3:.1f} ms",
            flush=True,
        )
    files = [r for r in rows if r["layout"] == "files"]
    if len(files) > 1:
        a, b = files[0], files[-1]
        print(
            f"files: {b['frames'] / a['frames']:.0f}x the frames: "
            f"{b['total'] / a['total']:.1f}x the time, "
            f"{b['peak_rss_kib'] / a['peak_rss_kib']:.2f}x the peak memory"
        )
    for r in rows:
        fps = r["frames"] / r["total"]
        peak = r["peak_rss_kib"] * 1024 / GIB
        limit = 1.0 if r["layout"] == "one-file" else 1.5 if r["frames"] >= 1e8 else None
        verdict = f"{fps / 2e6:.2f}x of the 2 M frames/s target"
        if limit is not None:
            verdict += f"; peak {peak:.2f} GiB of the {limit} GiB target: " + (
                "met" if peak <= limit and fps >= 2e6 else "NOT met"
            )
        print(f"target {r['layout']:>8} {r['frames']:>12,}: {verdict}")


if __name__ == "__main__":
    main()
