"""``python -m frameskip_metaworld ...``: the ``frameskip bench`` command group."""

from frameskip_metaworld.cli import bench

if __name__ == "__main__":
    bench(prog_name="frameskip-metaworld")
