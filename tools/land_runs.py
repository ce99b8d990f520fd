"""Land the finished runs of a device call's tarball (tools/device_slice.sh's `runs.tgz`) in the repository.

    python tools/land_runs.py runs.tgz experiments/results/FAMILY [NAME ...]

Each run folder in the tarball (a folder with a config.json) that has finished (its final.json is there) has its
results copied to DEST/NAME/: config.json, metrics.csv, final.json, calls.json, for maze runs visits.npy, and
chunk_costs.json: the run's step, update and generation costs fitted to its TensorBoard file's chunk wall times
(tools/chunk_costs.py), since that file stays behind with the checkpoints and the compilation cache. An unfinished
run is named and skipped. A run already landed with other contents is not overwritten (nothing written is lost): the
script names the file and stops before copying anything, unless --replace is given. NAMEs pick runs; without them
every finished run lands.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import sys
import tarfile
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tools.chunk_costs import chunk_table, fit  # noqa: E402

RESULTS = ("config.json", "metrics.csv", "final.json", "calls.json", "visits.npy", "chunk_costs.json")


def write_chunk_costs(name: str, folder: str) -> None:
    """folder/chunk_costs.json from the run's TensorBoard file, if it has one; says why when it cannot."""
    if not os.path.isdir(os.path.join(folder, "tb")):
        return
    try:
        costs = {"run": name, **fit(chunk_table(folder))}
    except (ValueError, KeyError, FileNotFoundError) as e:
        print(f"no chunk costs for {name}: {e}")
        return
    with open(os.path.join(folder, "chunk_costs.json"), "w") as f:
        json.dump(costs, f, indent=1, sort_keys=True)


def run_folders(root: str) -> dict[str, str]:
    """{run name: folder} for every folder under root that holds a config.json (the tarball's layout may nest)."""
    found = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d not in ("checkpoints", "tb", "jax-cache")]
        if "config.json" in files:
            name = os.path.basename(folder)
            if name in found:
                raise SystemExit(f"two run folders are named {name!r} in the tarball: {found[name]} and {folder}")
            found[name] = folder
    return found


def land(tarball: str, dest: str, names: list[str] | None = None, replace: bool = False) -> list[str]:
    """Copies the finished runs; returns the names landed. Raises SystemExit with one line on a conflict."""
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tarball) as tar:
            tar.extractall(tmp, filter="data")
        runs = run_folders(tmp)
        if names:
            missing = [n for n in names if n not in runs]
            if missing:
                raise SystemExit(f"not in {tarball}: {', '.join(missing)} (it holds: {', '.join(sorted(runs))})")
            runs = {n: runs[n] for n in names}
        plan = []
        for name, folder in sorted(runs.items()):
            if not os.path.exists(os.path.join(folder, "final.json")):
                print(f"skipped {name}: not finished (no final.json)")
                continue
            write_chunk_costs(name, folder)
            for f in RESULTS:
                src, dst = os.path.join(folder, f), os.path.join(dest, name, f)
                if not os.path.exists(src):
                    continue
                if os.path.exists(dst) and not filecmp.cmp(src, dst, shallow=False) and not replace:
                    raise SystemExit(f"{dst} is already there with other contents: nothing copied "
                                     f"(pass --replace to overwrite it)")
                plan.append((name, src, dst))
        for name, src, dst in plan:
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            shutil.copyfile(src, dst)
        landed = sorted({name for name, _, _ in plan})
        for name in landed:
            print(f"landed {name} in {os.path.join(dest, name)}")
        return landed


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tarball")
    p.add_argument("dest", help="experiments/results/FAMILY")
    p.add_argument("names", nargs="*", help="the runs to land (default: every finished one)")
    p.add_argument("--replace", action="store_true", help="overwrite results already landed with other contents")
    a = p.parse_args(argv)
    if not os.path.isfile(a.tarball):
        sys.exit(f"tarball {a.tarball!r} is not a file")
    land(a.tarball, a.dest, a.names or None, a.replace)


if __name__ == "__main__":
    main()
