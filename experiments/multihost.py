"""Seeds (or a sweep) over every device of several hosts: one process per host (or per GPU), all started with the
same arguments; ``jax.distributed.initialize`` joins them, ``jax.devices()`` then lists every device of every
host, and ``jerl.train.train`` splits the runs over all of them.

    # one process, whatever machine (no initialize):
    python experiments/multihost.py --env point --frames 2000 --seeds 0 1
    # two hosts, one process each (the seed count must be a multiple of the global device count):
    host0$ python experiments/multihost.py --coordinator host0:7654 --num-processes 2 --process-id 0 \\
               --env ant --seeds $(seq 0 15) --out /shared/runs/ant16
    host1$ python experiments/multihost.py --coordinator host0:7654 --num-processes 2 --process-id 1 \\
               --env ant --seeds $(seq 0 15) --out /shared/runs/ant16
    # under SLURM, Open MPI or on Cloud TPU, JAX finds the coordinator and the process ids itself:
    srun python experiments/multihost.py --auto --env ant --seeds $(seq 0 31) --out /shared/runs/ant32

``--out`` must be a folder every process can write (checkpoints are written by every process, each its own
runs' shards); metrics, TensorBoard and final.json are written by process 0 alone. A run resumes (``--resume``)
on any number of hosts and devices, as long as the seed count divides over them.
"""
from __future__ import annotations

import argparse
import os
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets  # noqa: E402
from jerl.train import train  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--coordinator", default=None, help="host:port of process 0, reachable from every process")
    p.add_argument("--num-processes", type=int, default=None)
    p.add_argument("--process-id", type=int, default=None)
    p.add_argument("--local-devices", type=int, nargs="+", default=None,
                   help="this process's GPUs (ids), when a host runs one process per GPU")
    p.add_argument("--auto", action="store_true",
                   help="jax.distributed.initialize() with no arguments (SLURM, Open MPI, Cloud TPU)")
    p.add_argument("--env", default="ant")
    p.add_argument("--algo", default="evorainbow")
    p.add_argument("--frames", type=int, default=None, help="frames per seed; default: the preset's")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--devices", type=int, default=None, help="the first K global devices; default: all")
    p.add_argument("--out", default=None, help="a folder every process can write; default: no files")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    a = p.parse_args()

    if a.auto:
        jax.distributed.initialize()
    elif a.coordinator is not None:
        # Before anything touches a device: initialize fixes which devices this process owns.
        jax.distributed.initialize(coordinator_address=a.coordinator, num_processes=a.num_processes,
                                   process_id=a.process_id, local_device_ids=a.local_devices)
    main_process = jax.process_index() == 0
    print(f"process {jax.process_index()} of {jax.process_count()}: {jax.local_device_count()} local "
          f"device(s), {jax.device_count()} in all ({jax.devices()[0].device_kind})", flush=True)

    overrides = {} if a.frames is None else {"frames": a.frames}
    config, hp = presets.make(a.algo, a.env, **overrides)
    _, summary = train(config, hp, a.seeds, out_dir=a.out, progress=False,
                       resume=a.resume, devices=a.devices)
    if main_process:
        print(f"{a.algo} {a.env} x{len(a.seeds)} seeds on {summary['devices']} device(s): rl_return "
              f"{summary['rl_return_mean']:.1f} +- {summary['rl_return_std']:.1f}, {summary['wall_s']:.1f}s, "
              f"{summary['frames_per_s']:,.0f} frames/s", flush=True)


if __name__ == "__main__":
    main()
