#!/usr/bin/env python3
"""Run `ropa augment` as N shards on a Ray cluster, then `ropa merge` the shards.

    python scripts/ray_augment.py --config TASK.toml --out DIR --shards N \
        [--gpus-per-shard 1] [--cpus-per-shard 4] [--address auto] [--ropa PATH] [--retries 3]

Each shard I is one Ray task that runs `ropa augment --config TASK.toml --out DIR.shards/shard-I
--shard I/N --resume --no-progress` as a child process. A task that asks for GPUs gets them from Ray,
which sets CUDA_VISIBLE_DEVICES in the worker; the child inherits it. A shard whose process fails (a
killed node, a preempted worker, an out-of-memory kill) is retried by Ray and continues where it
stopped (`--resume`); a usage error (exit 2: a broken config) is not retried. When every shard has
finished, the driver runs `ropa merge --out DIR` over them: the result equals one `ropa augment` run
byte for byte (timing.json aside).

Paths must name the same files on every node (a shared file system), and `ropa` (with its Python
environment) must be installed there. Needs only `ray` (scripts/ray-requirements.txt); `make test-ray`
sets that up and runs this on a local Ray cluster.

--fail-once I is for testing: the first attempt of shard I is killed (SIGKILL) once it is under way.
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time


def shard_dir(root, i):
    return os.path.join(root, f"shard-{i}")


class ShardFailed(RuntimeError):
    """A shard's process failed in a way a retry with --resume can fix."""


class ShardRefused(RuntimeError):
    """`ropa augment` refused the shard (exit 2): retrying cannot help."""


def run_shard(ropa, config, root, i, n, threads, fail_once):
    """Body of one Ray task: returns (shard, wall seconds, attempt)."""
    out = shard_dir(root, i)
    log_path = os.path.join(root, f"shard-{i}.log")
    marker = os.path.join(root, f".ray-failed-once-{i}")
    inject = fail_once == i and not os.path.exists(marker)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    cmd = [ropa, "augment", "--config", config, "--out", out,
           "--shard", f"{i}/{n}", "--resume", "--no-progress"]
    t0 = time.monotonic()
    with open(log_path, "ab") as log:
        log.write(f"== {' '.join(cmd)} (CUDA_VISIBLE_DEVICES="
                  f"{os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')})\n".encode())
        log.flush()
        child = subprocess.Popen(cmd, stdout=log, stderr=log, env=env)
        if inject:
            # kill it once it is writing: a temporary file of its first episode exists
            while child.poll() is None:
                sub = os.path.join(out, "augmented")
                if os.path.isdir(sub) and os.listdir(sub):
                    child.send_signal(signal.SIGKILL)
                    break
                time.sleep(0.02)
            child.wait()
            with open(marker, "w") as f:
                f.write("killed on purpose by --fail-once\n")
            raise ShardFailed(f"shard {i}/{n}: killed on purpose (--fail-once); log {log_path}")
        code = child.wait()
    if code == 2:
        raise ShardRefused(f"shard {i}/{n}: ropa augment refused it (exit 2); see {log_path}")
    if code != 0:
        raise ShardFailed(f"shard {i}/{n}: ropa augment exited with {code}; see {log_path}")
    return i, time.monotonic() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="task config (TOML)")
    p.add_argument("--out", required=True, help="merged output directory (shards in OUT.shards/)")
    p.add_argument("--shards", type=int, required=True, help="number of shards (Ray tasks)")
    p.add_argument("--gpus-per-shard", type=float, default=1.0, help="Ray num_gpus per task (0: CPU)")
    p.add_argument("--cpus-per-shard", type=int, default=1, help="Ray num_cpus per task = torch threads")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. auto); default: start a local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (no --address)")
    p.add_argument("--ropa", default=os.environ.get("ROPA_BIN") or shutil.which("ropa"),
                   help="the ropa binary (default: $ROPA_BIN, else ropa on PATH)")
    p.add_argument("--retries", type=int, default=3, help="retries of a failed shard (with --resume)")
    p.add_argument("--fail-once", type=int, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if not a.ropa or not os.path.isfile(a.ropa):
        p.error("--ropa: no ropa binary (give --ropa PATH or set ROPA_BIN)")
    if not 1 <= a.shards <= 100000:
        p.error(f"--shards {a.shards}: expected 1 to 100000")
    if a.gpus_per_shard < 0 or a.cpus_per_shard < 1 or a.retries < 0:
        p.error("--gpus-per-shard >= 0, --cpus-per-shard >= 1 and --retries >= 0")
    ropa = os.path.abspath(a.ropa)
    config = os.path.abspath(a.config)
    out = os.path.abspath(a.out)
    if not os.path.isfile(config):
        p.error(f"--config {config}: no such file")
    if os.path.exists(os.path.join(out, "manifest.json")):
        p.error(f"--out {out} already holds a ropa augment output: use another --out")
    root = out.rstrip("/") + ".shards"
    os.makedirs(root, exist_ok=True)

    import ray  # only here: --help works without Ray

    if a.address:
        ray.init(address=a.address)
    else:
        ray.init(num_cpus=a.num_cpus, include_dashboard=False)
    task = ray.remote(
        num_gpus=a.gpus_per_shard,
        num_cpus=a.cpus_per_shard,
        max_retries=a.retries,
        retry_exceptions=[ShardFailed],
    )(run_shard)
    t0 = time.monotonic()
    pending = {
        task.remote(ropa, config, root, i, a.shards, a.cpus_per_shard, a.fail_once): i
        for i in range(a.shards)
    }
    failed = []
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(done[0])
        try:
            _, wall = ray.get(done[0])
            print(f"shard {i}/{a.shards}: done in {wall:.1f} s", flush=True)
        except Exception as e:  # the task's exception, wrapped by Ray
            failed.append(f"shard {i}/{a.shards}: {e}")
            print(f"shard {i}/{a.shards}: FAILED: {e}", file=sys.stderr, flush=True)
    ray.shutdown()
    if failed:
        print(f"error: {len(failed)} shard(s) failed; run the same command again to resume them",
              file=sys.stderr)
        return 1
    print(f"all {a.shards} shard(s) done in {time.monotonic() - t0:.1f} s; merging", flush=True)
    dirs = [shard_dir(root, i) for i in range(a.shards)]
    return subprocess.call([ropa, "merge", "--out", out, *dirs])


if __name__ == "__main__":
    sys.exit(main())
