"""Speed of the method core: scoring (AVI + TPI + gripper factor) plus pruning at 7 ratios.

Generates 2,000 synthetic trajectories of 60..400 frames with 7-D actions (gripper last),
times ``frameskip.score_and_prune_batch`` and compares it with a plain per-frame
Python-loop implementation of the same formulas kept in this file, run on a subset of the
trajectories; the two must select exactly the same frames. The two are timed in alternating
rounds (best of a few library runs, one reference run per round); the speed-up printed is
the median of the per-round ratios, with their range.

Then the default thread count against one thread, at the same size and at
``--large-factor`` times it (the trajectories repeated under fresh episode ids), also in
alternating rounds: the default must never be slower than one thread.

    python benchmarks/bench_core.py [--trajectories 2000] [--reference-trajectories 100]
                                    [--rounds 7] [--repeats 3] [--large-factor 16]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

import frameskip
from frameskip.api import default_threads, thread_count
from frameskip.testing import make_set

RATIOS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)
GRIPPER = 6


# -- the per-frame reference (default "full" config, no visual features) ------------------------


def _norm(u, v):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(u, v)))


def _minmax(xs, uniform):
    lo, hi = min(xs), max(xs)
    if hi - lo <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        return [uniform] * len(xs)
    return [(x - lo) / (hi - lo) for x in xs]


def reference_trajectory(actions: list[list[float]], ratios) -> dict[float, list[int]]:
    cfg = frameskip.preset("full")
    imp, pr = cfg.importance, cfg.pruning
    n, d = len(actions), len(actions[0])
    raw = [0.0] + [_norm(actions[t], actions[t - 1]) for t in range(1, n)]
    padded = list(raw)
    if n >= 2:
        padded[0] = raw[1]
    avi = []
    for t in range(n):
        window = actions[t + 1 : t + 1 + imp.avi_window]
        var = 0.0
        if len(window) >= 2:
            for j in range(d):
                col = [row[j] for row in window]
                mean = sum(col) / len(col)
                var += sum((x - mean) ** 2 for x in col) / len(col)
            var /= d
        avi.append(padded[t] + imp.avi_lambda * var)
    tpi = []
    for t in range(n):
        p = t / (n - 1) if n > 1 else 0.0
        q = math.exp(-((p - 0.5) ** 2) / imp.tpi_sigma2)
        tpi.append(q)
    peak = max(tpi)
    tpi = [q / peak for q in tpi]
    avi_n, tpi_n = _minmax(avi, 1.0), _minmax(tpi, 1.0)
    grip = [row[GRIPPER] for row in actions]
    span = max(grip) - min(grip)
    g = [0.0] + [abs(grip[t] - grip[t - 1]) / span if span > 0 else 0.0 for t in range(1, n)]
    combined = []
    for t in range(n):
        base = imp.alpha * avi_n[t] + imp.beta * 1.0 + imp.gamma * tpi_n[t]
        combined.append((base + imp.gripper_floor) * (1 + imp.gripper_boost * g[t]))
    forced = {0, n - 1}
    forced |= {t for t in range(n) if g[t] > imp.gripper_transition_tol}
    n_top = math.ceil(pr.action_change_fraction * n - 1e-9)
    by_change = sorted((t for t in range(n) if raw[t] > 0), key=lambda t: (-raw[t], t))
    forced |= set(by_change[:n_top])
    out = {}
    for r in ratios:
        k = n if r == 1.0 else min(n, max(pr.k_min, math.floor(r * n + 1e-9)))
        k = max(k, len(forced))
        # The quantile candidates, then count repair, exactly as the method states.
        ranked = sorted(range(n), key=lambda t: (-combined[t], t))
        theta = sorted(combined)[min(n - 1, max(0, math.ceil((1 - r) * n) - 1))]
        candidates = [t for t in ranked if combined[t] >= theta and t not in forced]
        chosen = set(forced)
        for t in candidates:
            if len(chosen) >= k:
                break
            chosen.add(t)
        for t in ranked:
            if len(chosen) >= k:
                break
            chosen.add(t)
        out[r] = sorted(chosen)
    return out


def compare_threads(actions, lengths, rounds: int, repeats: int) -> dict:
    """Frames/s of the default thread count and of one thread, timed in alternating rounds
    (best of ``repeats`` runs each); the median and range of the per-round ratios."""
    n_frames = int(lengths.sum())
    episodes = np.arange(lengths.size)

    def best(threads):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            frameskip.score_and_prune_batch(
                actions,
                lengths,
                RATIOS,
                gripper_dims=[GRIPPER],
                episode_indices=episodes,
                threads=threads,
            )
            times.append(time.perf_counter() - start)
        return n_frames / min(times)

    best(None)  # warm-up
    default_fps, one_fps = [], []
    for _ in range(rounds):
        default_fps.append(best(None))
        one_fps.append(best(1))
    ratios = sorted(d / o for d, o in zip(default_fps, one_fps))
    return {
        "frames": n_frames,
        "trajectories": int(lengths.size),
        "threads": thread_count(None, n_frames),
        "default": statistics.median(default_fps),
        "one": statistics.median(one_fps),
        "ratio": statistics.median(ratios),
        "range": (ratios[0], ratios[-1]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=2000)
    parser.add_argument("--reference-trajectories", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=7, help="alternating library/reference")
    parser.add_argument("--repeats", type=int, default=3, help="library runs per round")
    parser.add_argument(
        "--large-factor", type=int, default=16, help="the large size, in copies of the set"
    )
    args = parser.parse_args()

    data = make_set(args.trajectories, min_len=60, max_len=400, seed=0)
    n_frames = int(data.lengths.sum())
    k = args.reference_trajectories
    sub_frames = int(data.lengths[:k].sum())
    subset = [data.trajectory(i).tolist() for i in range(k)]

    def run_library():
        return frameskip.score_and_prune_batch(
            data.actions, data.lengths, RATIOS, gripper_dims=[GRIPPER]
        )

    result = run_library()  # warm-up
    # Library and reference alternate, so that a slow spell of a shared machine slows both.
    lib_fps, ref_fps = [], []
    for _ in range(args.rounds):
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            result = run_library()
            times.append(time.perf_counter() - start)
        lib_fps.append(n_frames / min(times))
        start = time.perf_counter()
        reference = [reference_trajectory(actions, RATIOS) for actions in subset]
        ref_fps.append(sub_frames / (time.perf_counter() - start))
    speedups = sorted(lib / ref for lib, ref in zip(lib_fps, ref_fps))
    mismatches = sum(
        reference[i][r] != result[r].trajectory(i).tolist() for i in range(k) for r in RATIOS
    )
    lib_median = statistics.median(lib_fps)
    print(f"trajectories: {args.trajectories}, frames: {n_frames}, ratios: {RATIOS}")
    print(
        f"library   : {lib_median / 1e6:6.2f} M frames/s (median over {args.rounds} rounds, "
        f"best of {args.repeats} runs each; range {min(lib_fps) / 1e6:.2f}-"
        f"{max(lib_fps) / 1e6:.2f})"
    )
    print(
        f"reference : {statistics.median(ref_fps) / 1e6:6.4f} M frames/s "
        f"({k} trajectories, {sub_frames} frames; range {min(ref_fps) / 1e6:.4f}-"
        f"{max(ref_fps) / 1e6:.4f})"
    )
    print(
        f"speed-up  : {statistics.median(speedups):8.0f}x   target >= 100x "
        f"(per-round range {speedups[0]:.0f}-{speedups[-1]:.0f}x)"
    )
    print(f"throughput: {lib_median / 5e6:8.2f}x of the 5 M frames/s target")
    print(
        f"agreement : {k * len(RATIOS) - mismatches}/{k * len(RATIOS)} (trajectory, ratio) "
        "selections identical"
    )
    sizes = [(data.actions, data.lengths)]
    if args.large_factor > 1:
        k = args.large_factor
        sizes.append((np.concatenate([data.actions] * k), np.concatenate([data.lengths] * k)))
    print(f"threads   : default for this machine: up to {default_threads()} (usable CPUs)")
    for actions, lengths in sizes:
        t = compare_threads(actions, lengths, args.rounds, args.repeats)
        print(
            f"threads   : {t['frames']:>10,} frames ({t['trajectories']:,} trajectories): "
            f"default ({t['threads']} thread{'s' if t['threads'] > 1 else ''}) "
            f"{t['default'] / 1e6:6.2f} M frames/s, 1 thread {t['one'] / 1e6:6.2f} M frames/s: "
            f"{t['ratio']:.2f}x (per-round range {t['range'][0]:.2f}-{t['range'][1]:.2f}x)"
        )
    if mismatches:
        raise SystemExit("library and reference disagree")


if __name__ == "__main__":
    main()
