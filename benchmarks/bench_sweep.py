"""Wall time of a sweep of short runs on local Ray workers vs one after another.

The baseline is the same sweep in this process, one run after another (``backend="local"``,
one torch and BLAS thread, as a 1-CPU Ray run has), timed in the same process.  Then the sweep on a
local Ray instance with 1, 2 and 4 workers (Ray started once, its start-up reported apart;
worker processes warmed up first); the modes alternate for ``--rounds`` rounds and the best
time of each counts (other load on the machine comes and goes).  Ray's overhead per run is
(1-worker Ray time - baseline) / runs.  Every mode computes the same numbers; the script
checks that.

    .venv/bin/python benchmarks/bench_sweep.py [--runs 8] [--steps 40] [--workers 1 2 4]
"""

from __future__ import annotations

import os

# Ray starts its workers with OMP_NUM_THREADS=1 (numpy's and scipy's BLAS too): the
# in-process baseline gets the same, or it would pay for oversubscribed BLAS threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

import escherkit as ek  # noqa: E402


def spec(runs: int, steps: int, size: int, mesh: int) -> dict:
    return {"base": {"guidance": {"kind": "image", "target": "bird"}, "steps": steps,
                     "mesh_resolution": mesh, "render_size": size, "texture_size": size,
                     "batch_size": 1, "augment": False, "checkpoint_every": max(steps // 2, 1)},
            "grid": {"seed": list(range(runs))}}


def timed_sweep(grid, root, **kw):
    t = time.perf_counter()
    df = ek.sweep(grid, root, progress=False, **kw)
    dt = time.perf_counter() - t
    if not (df["status"] == "done").all() or df["reused"].any():
        raise RuntimeError(f"benchmark sweep did not run every config afresh:\n{df}")
    return dt, list(df["loss"]), float(df["seconds"].sum())


def _warm():
    import escherkit  # noqa: F401  (the import a run pays once per worker process)

    return os.getpid()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--size", type=int, default=64, help="render and texture pixels")
    ap.add_argument("--mesh", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--rounds", type=int, default=2, help="repeats of every mode (best counts)")
    ap.add_argument("--quick", action="store_true", help="2 runs of 2 steps, 1 and 2 workers")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.steps, args.size, args.mesh, args.workers = 2, 2, 32, 6, [1, 2]
        args.rounds = 1
    import ray

    grid = spec(args.runs, args.steps, args.size, args.mesh)
    threads = torch.get_num_threads()
    t_seq, times = float("inf"), {w: float("inf") for w in args.workers}
    busy = {}  # run seconds summed over the runs / wall time: runs in flight on average
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        ray.init(num_cpus=max(args.workers), include_dashboard=False, log_to_driver=False)
        t_init = time.perf_counter() - t
        try:
            warm = ray.remote(_warm)
            pids = set(ray.get([warm.remote() for _ in range(4 * max(args.workers))]))
            torch.set_num_threads(1)
            ek.sweep(spec(1, 1, args.size, args.mesh), f"{tmp}/warm", backend="local",
                     progress=False)  # first-call costs out of the baseline
            for k in range(args.rounds):  # modes alternate; the best of the rounds counts
                torch.set_num_threads(1)
                dt, ref, _ = timed_sweep(grid, f"{tmp}/seq{k}", backend="local")
                t_seq = min(t_seq, dt)
                torch.set_num_threads(threads)
                for w in args.workers:
                    dt, losses, run_s = timed_sweep(grid, f"{tmp}/ray{w}-{k}", workers=w)
                    if dt < times[w]:
                        times[w], busy[w] = dt, run_s / dt
                    if losses != ref:
                        raise RuntimeError(f"{w} workers: losses differ from the in-process "
                                           "runs")
        finally:
            ray.shutdown()
            torch.set_num_threads(threads)
    print(f"{args.runs} runs of {args.steps} steps ({args.size} px, mesh {args.mesh}), "
          f"{os.cpu_count()} CPUs; load average at the end {os.getloadavg()[0]:.1f}")
    print(f"one after another (baseline)  {t_seq:7.2f} s   1.00x  "
          f"({t_seq / args.runs:.2f} s a run)")
    for w, t in times.items():
        print(f"Ray, {w} worker{'s' if w > 1 else ' '}              {t:7.2f} s  "
              f"{t_seq / t:5.2f}x   {busy[w]:.2f} runs in flight on average")
    if 1 in times:
        print(f"Ray overhead per run          {1e3 * (times[1] - t_seq) / args.runs:7.0f} ms "
              f"(1 worker vs baseline)")
    print(f"Ray start-up (once)           {t_init:7.2f} s  ({len(pids)} worker processes "
          f"warmed)")
    return t_seq, times


if __name__ == "__main__":
    main()
