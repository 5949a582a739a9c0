"""Run a configuration: collect (once), score (one cache per variant), train and evaluate
every (variant, ratio, warmup, budget, seed) run, one JSON result file per finished run.

Layout of the output directory::

    data/                  the collection (LeRobot dataset, stages.yaml, collection.json)
    caches/<variant>/      FrameSkip caches (``random-seed<k>``: the random preset per seed)
    runs/<run id>.json     one finished run (spec, success per task and episode, training log)
    bench.json             the configuration, the caches' VAC encoders and timings

A run whose JSON exists with the same digest (its spec, the training and evaluation
settings, the dataset fingerprint and the cache's configuration and VAC source) is not
redone, so an interrupted run resumes where it stopped. Runs are executed in ``workers``
processes (spawned, one torch thread each).
"""

from __future__ import annotations

import inspect
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from frameskip.fileio import write_json_atomic
from frameskip_metaworld.collect import Collection, collect
from frameskip_metaworld.config import (
    FULL_FRAME,
    ORACLE,
    ORACLE_WINDOW,
    BenchConfig,
    RunSpec,
    digest,
    parse_variant,
    variant_slug,
)

logger = logging.getLogger(__name__)

DATA_DIR = "data"
CACHES_DIR = "caches"
RUNS_DIR = "runs"
SUMMARY_FILE = "bench.json"
RUN_FORMAT = "frameskip-bench-run/1"


# -- caches ---------------------------------------------------------------------------------------


def frameskip_config(variant: str, cfg: BenchConfig, seed: int = 0):
    """The scoring configuration of a variant: its preset, the GMM prior when the preset uses
    TPI and ``cfg.tpi_prior`` is ``gmm``, the training seed for a random selection, then the
    variant's own overrides (full-frame uses ``full``'s cache at r = 1.0)."""
    from frameskip.config import FrameSkipConfig

    name, overrides = parse_variant(variant)
    base = FrameSkipConfig.from_dict({"preset": name, **overrides})
    data: dict = {"preset": name, "importance": {}, "pruning": {}}
    if base.importance.use_tpi and cfg.tpi_prior == "gmm":
        data["importance"]["tpi_prior"] = "gmm"
    if base.pruning.selection == "random":
        data["pruning"]["seed"] = int(seed)
    if base.pruning.selection == "idle":  # Meta-World's actions are xyz deltas
        data["pruning"]["idle_signal"] = "magnitude"
    for section, values in overrides.items():
        data[section].update(values)
    return FrameSkipConfig.from_dict(data)


def uses_seed(variant: str) -> bool:
    """Whether a variant's selection depends on the training seed (random selection)."""
    from frameskip.config import FrameSkipConfig

    if variant == ORACLE:
        return True  # its uniform fill is drawn per training seed
    name, overrides = parse_variant(variant)
    return FrameSkipConfig.from_dict({"preset": name, **overrides}).pruning.selection == "random"


def cache_name(variant: str, seed: int) -> str:
    """Directory of a variant's cache: one per variant (``full+gap8`` -> ``full_gap8``), one
    per training seed for random selections (``random-seed3``)."""
    if variant == FULL_FRAME:
        return "full"
    slug = variant_slug(variant)
    return f"{slug}-seed{seed}" if uses_seed(variant) else slug


def build_cache(dataset: Path, fs_config, *, ratios, out: Path, annotations, vac: str | None):
    """``Cache.build`` with the VAC encoder when the config uses VAC and this version of the
    library accepts ``vac=``; returns ``(cache, vac_info)``."""
    from frameskip import Cache
    from frameskip.cache import CacheMismatchError

    requested = vac if fs_config.importance.use_vac else None
    kwargs: dict = {}
    note = None
    if requested:
        if "vac" in inspect.signature(Cache.build).parameters:
            kwargs["vac"] = requested
        else:
            note = "Cache.build has no vac= parameter in this version: VAC is uniform"
            logger.warning("%s (%s)", note, fs_config.preset)

    def build(force: bool = False, **extra):
        return Cache.build(
            dataset,
            config=fs_config,
            ratios=list(ratios),
            out=out,
            annotations=annotations,
            force=force,
            **extra,
        )

    try:
        try:
            cache = build(**kwargs)
        except CacheMismatchError as err:
            logger.info("rebuilding %s: %s", out, err)
            cache = build(force=True, **kwargs)
    except ImportError as err:
        if not kwargs:
            raise
        note = f"VAC encoder {requested!r} unavailable ({err}): VAC is uniform"
        logger.warning(note)
        cache = build(force=True)
    manifest_vac = cache.manifest.get("vac") or {}
    info = {
        "requested": requested,
        "encoder": manifest_vac.get("encoder"),
        "label": manifest_vac.get("label") or manifest_vac.get("note"),
        "key": manifest_vac.get("key"),
        "note": note,
    }
    return cache, info


# -- one run --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """Everything a worker needs for one run (picklable)."""

    spec: RunSpec
    config: BenchConfig
    dataset: str
    cache: str
    cache_info: dict
    fingerprint: str
    digest: str
    path: str
    regime: str
    horizons: dict
    camera: str | None = None


_MEMO: dict = {}


def _init_worker(threads: int = 1) -> None:
    import torch

    torch.set_num_threads(threads)
    logging.basicConfig(level=logging.WARNING)


def _memo(key, make):
    if key not in _MEMO:
        _MEMO[key] = make()
    return _MEMO[key]


def schedule_of(spec: RunSpec, cfg: BenchConfig):
    from frameskip.training import RatioSchedule

    if spec.variant == FULL_FRAME:
        return RatioSchedule.full_frame()
    return RatioSchedule(
        warmup_steps=spec.warmup,
        pruned_ratio=spec.ratio,
        pruned_batches=cfg.pruned_batches,
        full_batches=cfg.full_batches,
    )


def execute(job: Job) -> dict:
    """Train and evaluate one run and write its JSON atomically; returns the record."""
    import torch

    from frameskip import Cache
    from frameskip.cache import ratio_key
    from frameskip_metaworld.data import ChunkDataset, load_arrays
    from frameskip_metaworld.evaluate import EnvPool, evaluate
    from frameskip_metaworld.train import train_policy

    cfg, spec = job.config, job.spec
    tasks = tuple(cfg.collect.tasks)
    image = cfg.train.policy == "image"
    camera = job.camera if image else None
    arrays = _memo(
        ("arrays", job.dataset, tasks, camera), lambda: load_arrays(job.dataset, tasks, camera)
    )
    base = _memo(
        ("base", job.dataset, tasks, cfg.train.chunk, camera),
        lambda: ChunkDataset(arrays, cfg.train.chunk),
    )
    size = cfg.collect.image_size if image else 0
    pool = _memo(("pool", size), lambda: EnvPool(size, cfg.collect.camera))
    cache = Cache.load(job.cache)
    schedule = schedule_of(spec, cfg)
    start = time.perf_counter()
    curve: list[dict] = []

    def evaluate_checkpoint(step: int, policy) -> None:
        t0 = time.perf_counter()
        eps = evaluate(
            policy,
            tasks,
            cfg.eval,
            flow_steps=cfg.train.flow_steps,
            pool=pool,
            horizons=job.horizons,
        )
        rates = {t: sum(e["success"]) / len(e["success"]) for t, e in eps.items()}
        curve.append(
            {
                "step": step,
                "success": rates,
                "mean_success": sum(rates.values()) / len(rates),
                "episodes": eps,
                "seconds": time.perf_counter() - t0,
            }
        )

    policy, log = train_policy(
        arrays,
        cache,
        schedule,
        cfg.train,
        steps=spec.steps,
        seed=spec.seed,
        base=base,
        checkpoints=cfg.checkpoint_steps(spec.steps),
        on_checkpoint=evaluate_checkpoint,
    )
    episodes = curve[-1]["episodes"]
    success = {t: sum(e["success"]) / len(e["success"]) for t, e in episodes.items()}
    record = {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "digest": job.digest,
        "spec": spec.key(),
        "config_name": cfg.name,
        "regime": job.regime,
        "tasks": list(tasks),
        "success": success,
        "mean_success": sum(success.values()) / len(success),
        "episodes": episodes,
        "checkpoints": [{k: v for k, v in c.items()} for c in curve],
        "train": log.to_dict(),
        "eval_seconds": sum(c["seconds"] for c in curve),
        "policy": cfg.train.policy,
        "seconds": time.perf_counter() - start,
        "schedule": schedule.to_dict(),
        "cache": {
            "path": job.cache,
            "preset": cache.config.preset,
            "config_hash": cache.config_hash,
            "vac": job.cache_info,
            "achieved": cache.manifest.get("achieved", {}).get(ratio_key(spec.ratio)),
        },
        "data": {"fingerprint": job.fingerprint, "frames": arrays.num_frames},
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
        },
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json_atomic(Path(job.path), record)
    return record


def digest_of_run(spec: RunSpec, cfg: BenchConfig, fingerprint: str, cache) -> str:
    """What a stored result must match to be reused: the spec, the training and evaluation
    settings, the tasks, the dataset and the cache's configuration and VAC source; for the
    oracle also its definition (window, events) when it differs from the first one's (window
    4 around grasp, release, success), so results of that definition stay valid."""
    from frameskip_metaworld.oracle import EVENTS

    vac_key = (cache.manifest.get("vac") or {}).get("key")
    key = {
        "spec": spec.key(),
        "result": cfg.result_key(),
        "tasks": list(cfg.collect.tasks),
        "data": fingerprint,
        "cache": [cache.config_hash, vac_key],
    }
    definition = {"window": ORACLE_WINDOW, "events": list(EVENTS)}
    if spec.variant == ORACLE and definition != {
        "window": 4,
        "events": ["grasp", "release", "success"],
    }:
        key["oracle"] = definition
    return digest(key)


def is_done(path: Path, run_digest: str) -> bool:
    """A finished run with this digest exists at ``path``."""
    try:
        return json.loads(path.read_text()).get("digest") == run_digest
    except (OSError, ValueError):
        return False


# -- the whole configuration ----------------------------------------------------------------------


def check_seeds_disjoint(collection: Collection, cfg: BenchConfig) -> None:
    """Refuse a collection whose demonstration seeds (kept or failed) include an
    evaluation seed: the policy would be evaluated on variants it was trained on."""
    used = {int(e["seed"]) for e in collection.episodes}
    for row in collection.info.get("per_task", {}).values():
        used.update(int(s) for s in row.get("failed_seeds", []))
    evaluation = set(range(cfg.eval.seed, cfg.eval.seed + cfg.eval.episodes))
    overlap = sorted(used & evaluation)
    if overlap:
        last = cfg.eval.seed + cfg.eval.episodes - 1
        raise ValueError(
            f"{collection.root}: demonstration seeds {overlap[:5]} (of {len(overlap)}) are also "
            f"evaluation seeds ({cfg.eval.seed}..{last}); move eval.seed past the "
            "demonstrations' seeds"
        )


@dataclass
class BenchPlan:
    """The collection, caches and jobs of a configuration (nothing trained yet)."""

    collection: Collection
    jobs: list[Job]
    done: list[Path]
    caches: dict[str, dict]


def plan(
    cfg: BenchConfig,
    out: str | Path,
    *,
    collect_progress: Callable[[str, int, int], None] | None = None,
) -> BenchPlan:
    """Collect (or reuse), build every cache, and list the runs still to do."""
    from frameskip.annotations import load_annotations

    out = Path(out)
    collection = collect(
        cfg.collect_spec(),
        out / DATA_DIR,
        progress=collect_progress,
        workers=cfg.collect_workers,
    )
    check_seeds_disjoint(collection, cfg)
    annotations = load_annotations(collection.annotations)
    runs = cfg.runs()
    built: dict[str, tuple] = {}
    for spec in runs:
        name = cache_name(spec.variant, spec.seed)
        if name in built:
            continue
        fs_cfg = frameskip_config(spec.variant, cfg, spec.seed)
        if spec.variant == ORACLE:
            from frameskip_metaworld.oracle import build_oracle_cache

            oracle = build_oracle_cache(
                collection,
                fs_cfg,
                ratios=cfg.cache_ratios,
                out=out / CACHES_DIR / name,
                window=ORACLE_WINDOW,
                seed=spec.seed,
            )
            built[name] = (oracle, {"requested": None, "oracle_window": ORACLE_WINDOW})
            continue
        built[name] = build_cache(
            collection.dataset,
            fs_cfg,
            ratios=cfg.cache_ratios,
            out=out / CACHES_DIR / name,
            annotations=annotations,
            vac=cfg.vac,
        )
    from frameskip_metaworld.evaluate import task_horizons

    fingerprint = next(iter(built.values()))[0].fingerprint
    horizons = task_horizons(cfg.eval, collection.episodes)
    jobs, done = [], []
    for spec in runs:
        cache, info = built[cache_name(spec.variant, spec.seed)]
        run_digest = digest_of_run(spec, cfg, fingerprint, cache)
        path = out / RUNS_DIR / run_file_name(spec, cfg)
        if is_done(path, run_digest):
            done.append(path)
            continue
        jobs.append(
            Job(
                spec=spec,
                config=cfg,
                dataset=str(collection.dataset),
                cache=str(cache.path),
                cache_info=info,
                fingerprint=fingerprint,
                digest=run_digest,
                path=str(path),
                regime=cfg.collect.regime,
                horizons=horizons,
                camera=collection.info.get("camera_key"),
            )
        )
    # Seed-major order: an interrupted run leaves whole seeds; longer budgets first.
    jobs.sort(key=lambda j: (j.spec.seed, -j.spec.steps))
    caches = {name: info for name, (_, info) in built.items()}
    return BenchPlan(collection=collection, jobs=jobs, done=done, caches=caches)


def run_jobs(
    jobs: list[Job],
    *,
    workers: int = 1,
    on_done: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Execute ``jobs`` (in-process for one worker, else a spawned pool)."""
    records = []
    if not jobs:
        return records
    if workers <= 1:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for job in jobs:
                records.append(execute(job))
                if on_done:
                    on_done(records[-1])
        finally:
            torch.set_num_threads(threads)
        return records
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
        for record in pool.imap_unordered(execute, jobs):
            records.append(record)
            if on_done:
                on_done(record)
    return records


def run_bench(
    cfg: BenchConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    collect_progress: Callable[[str, int, int], None] | None = None,
    on_plan: Callable[[BenchPlan], None] | None = None,
    on_done: Callable[[dict], None] | None = None,
) -> dict:
    """Collect, score, train and evaluate everything ``cfg`` asks for; returns the summary
    written to ``bench.json``."""
    out = Path(out)
    start = time.perf_counter()
    the_plan = plan(cfg, out, collect_progress=collect_progress)
    if on_plan:
        on_plan(the_plan)
    workers = cfg.workers if workers is None else workers
    records = run_jobs(the_plan.jobs, workers=workers, on_done=on_done)
    return write_summary(cfg, out, the_plan, records, workers, time.perf_counter() - start)


def write_summary(
    cfg: BenchConfig, out: Path, the_plan: BenchPlan, records: list, workers: int, seconds: float
) -> dict:
    """Write ``bench.json`` (configuration, collection, caches' VAC encoders, timings; earlier
    invocations are kept under ``history``) and return it."""
    out = Path(out)
    summary = {
        "config": cfg.to_dict(),
        "regime": cfg.collect.regime,
        "collection": {
            "frames": the_plan.collection.info["frames"],
            "episodes": len(the_plan.collection.episodes),
            "per_task": the_plan.collection.info["per_task"],
            "seconds": the_plan.collection.info["seconds"],
        },
        "caches": the_plan.caches,
        "runs": {"total": len(the_plan.jobs) + len(the_plan.done), "reused": len(the_plan.done)},
        "ran": len(records),
        "workers": workers,
        "seconds": {
            "total": seconds,
            "run_compute": sum(r.get("seconds", 0.0) for r in records),
        },
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    history = []
    previous = out / SUMMARY_FILE
    if previous.is_file():
        try:
            old = json.loads(previous.read_text())
            history = old.get("history", []) + [
                {k: old.get(k) for k in ("ran", "seconds", "finished", "workers")}
            ]
        except ValueError:
            history = []
    summary["history"] = history
    write_json_atomic(previous, summary)
    return summary


def run_file_name(spec: RunSpec, cfg: BenchConfig) -> str:
    """``<run id>.json`` for the state policy, ``<run id>-<policy>.json`` for another, so
    that state and image runs kept in one output folder never replace each other."""
    policy = cfg.train.policy
    return f"{spec.run_id}.json" if policy == "state" else f"{spec.run_id}-{policy}.json"


def load_records(out: str | Path) -> list[dict]:
    """Every run JSON under ``out/runs``."""
    records = []
    for path in sorted((Path(out) / RUNS_DIR).glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except ValueError:
            logger.warning("skipping unreadable %s", path)
            continue
        if data.get("format") == RUN_FORMAT:
            records.append(data)
    return records


def expected_digests(cfg: BenchConfig, out: str | Path) -> dict[str, str] | None:
    """run id -> digest each run of ``cfg`` must carry, from the caches on disk (None if the
    collection or a cache is missing)."""
    from frameskip import Cache

    out = Path(out)
    try:
        Collection.load(out / DATA_DIR)
    except FileNotFoundError:
        return None
    result, fingerprint = {}, None
    for spec in cfg.runs():
        path = out / CACHES_DIR / cache_name(spec.variant, spec.seed)
        try:
            cache = Cache.load(path)
        except Exception:  # noqa: BLE001 - a missing cache means the run is not comparable
            return None
        fingerprint = fingerprint or cache.fingerprint
        result[spec.run_id] = digest_of_run(spec, cfg, fingerprint, cache)
    return result


__all__ = [
    "BenchPlan",
    "Job",
    "build_cache",
    "cache_name",
    "digest_of_run",
    "expected_digests",
    "execute",
    "frameskip_config",
    "is_done",
    "load_records",
    "plan",
    "run_bench",
    "run_jobs",
    "write_summary",
]
