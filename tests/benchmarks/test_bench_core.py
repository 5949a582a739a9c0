"""The benchmark's per-frame reference must agree with the library (not timed here)."""

import importlib.util
from pathlib import Path

import frameskip
from frameskip.testing import make_set

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_core.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_core", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reference_agrees_with_library():
    bench = load_bench()
    data = make_set(12, min_len=24, max_len=120, seed=5)
    result = frameskip.score_and_prune_batch(
        data.actions, data.lengths, bench.RATIOS, gripper_dims=[6]
    )
    for i in range(12):
        ref = bench.reference_trajectory(data.trajectory(i).tolist(), bench.RATIOS)
        for r in bench.RATIOS:
            assert ref[r] == result[r].trajectory(i).tolist()


def test_benchmark_runs_end_to_end(capsys):
    bench = load_bench()
    import sys

    argv = sys.argv
    sys.argv = [
        "bench_core.py",
        "--trajectories",
        "30",
        "--reference-trajectories",
        "5",
        "--repeats",
        "1",
        "--rounds",
        "2",
    ]
    try:
        bench.main()
    finally:
        sys.argv = argv
    out = capsys.readouterr().out
    assert "speed-up" in out and "35/35" in out
    # default threads against one thread, at the set's size and 16 times it
    assert out.count("1 thread ") == 2 and "(1 thread)" in out
