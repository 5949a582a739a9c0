"""Meta-World reproduction harness: the ``frameskip bench`` commands as a script.

    python benchmarks/bench_metaworld.py run --config default --out /tmp/frameskip-bench/default
    python benchmarks/bench_metaworld.py table --config default --out /tmp/frameskip-bench/default

Same commands, options and output as ``frameskip bench ...`` (see ``docs/results.md``).
"""

from frameskip.bench.cli import bench

if __name__ == "__main__":
    bench()
