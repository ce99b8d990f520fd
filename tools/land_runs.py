"""Land the finished runs of a device call's tarball (tools/device_slice.sh's `runs.tgz`) in the repository.

    python tools/land_runs.py runs.tgz experiments/results/FAMILY [NAME ...]

Each run folder in the tarball (a folder with a config.json) that has finished (its final.json is there) has its
results copied to DEST/NAME/: config.json, metrics.csv as metrics.csv.gz, final.json, calls.json, for maze runs
visits.npy, and chunk_costs.json: the run's step, update and generation costs fitted to its TensorBoard file's chunk
wall times (tools/chunk_costs.py), since that file stays behind with the checkpoints and the compilation cache.
metrics.csv is gzipped (about 3.6x smaller) because every device call sends the working tree, landed results
included, and that is limited to 64 MiB; the gzip holds no time or file name, so landing a run twice writes the
same bytes. Read it with `zcat metrics.csv.gz`, or pandas.read_csv; jerl's readers take either form. An unfinished
run is named and skipped. A run already landed with other contents is not overwritten (nothing written is lost): the
script names the file and stops before copying anything, unless --replace is given. A metrics.csv.gz (or a plain
metrics.csv landed before) is compared by its decompressed content; one that cannot be read (a landing killed
mid-write, before gzips were written by rename) is refused like other contents, and --replace mends it. A run folder
packed from landed results (metrics.csv.gz, no metrics.csv) lands as well. NAMEs pick runs; without them every finished
run lands.
"""
from __future__ import annotations

import argparse
import filecmp
import gzip
import io
import json
import os
import shutil
import sys
import tarfile
import tempfile
import zlib

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tools.chunk_costs import chunk_table, fit  # noqa: E402

RESULTS = ("config.json", "metrics.csv", "final.json", "calls.json", "visits.npy", "chunk_costs.json")


def gzipped(data: bytes) -> bytes:
    """``data`` gzipped the same way each time: no time or file name in the header, so the same metrics give the
    same bytes (and no change in git) however often they are landed."""
    out = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=out, mtime=0, compresslevel=9) as f:
        f.write(data)
    return out.getvalue()


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def _content(path: str) -> bytes | None:
    """A landed metrics file's bytes, decompressed where it is a .gz; None for a .gz that is not whole (a landing
    killed mid-write before they were written by rename), which then counts as other contents: refused, or replaced
    with --replace."""
    if not path.endswith(".gz"):
        return _read(path)
    try:
        return gzip.decompress(_read(path))
    except (OSError, EOFError, zlib.error):
        return None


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


def _work_folders(root: str) -> list[str]:
    """The folders one level inside the tarball's top folder (RUNS/NAME), whatever they hold."""
    tops = [os.path.join(root, d) for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))]
    return [os.path.join(t, d) for t in tops for d in os.listdir(t)
            if os.path.isdir(os.path.join(t, d)) and d != "jax-cache"]


def land(tarball: str, dest: str, names: list[str] | None = None, replace: bool = False) -> list[str]:
    """Copies the finished runs; returns the names landed. Raises SystemExit with one line on a conflict."""
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tarball) as tar:
            tar.extractall(tmp, filter="data")
        runs = run_folders(tmp)
        for folder in sorted(set(_work_folders(tmp)) - set(runs.values())):
            files = sorted(os.listdir(folder))
            print(f"not a run, left alone: {os.path.relpath(folder, tmp)} ({', '.join(files)}): a slice's TAIL work? "
                  "copy what it wrote by hand")
        if names:
            missing = [n for n in names if n not in runs]
            if missing:
                raise SystemExit(f"not in {tarball}: {', '.join(missing)} (it holds: {', '.join(sorted(runs))})")
            runs = {n: runs[n] for n in names}
        plan = []       # (name, the source file, where it lands, its gzipped bytes for metrics.csv, else None)
        stale = []      # plain metrics.csv files landed before, whose content the new metrics.csv.gz holds
        for name, folder in sorted(runs.items()):
            if not os.path.exists(os.path.join(folder, "final.json")):
                print(f"skipped {name}: not finished (no final.json)")
                continue
            write_chunk_costs(name, folder)
            for f in RESULTS:
                src, dst = os.path.join(folder, f), os.path.join(dest, name, f)
                if f == "metrics.csv" and not os.path.exists(src) and os.path.exists(src + ".gz"):
                    src = src + ".gz"           # a run folder packed from landed results
                if not os.path.exists(src):
                    continue
                if f == "metrics.csv":
                    packed = dst + ".gz"
                    data = _content(src)
                    if data is None:
                        raise SystemExit(f"{name}: {src} in {tarball} cannot be read as gzip: nothing copied")
                    found = {p: _content(p) for p in (dst, packed) if os.path.exists(p)}    # each read once
                    there = list(found)
                    other = [p for p in there if found[p] != data]
                    if other and not replace:
                        what = "other contents" if found[other[0]] is not None else "a gzip that cannot be read"
                        raise SystemExit(f"{other[0]} is already there with {what}: nothing copied "
                                         f"(pass --replace to overwrite it)")
                    stale += [dst] if dst in there else []
                    # a metrics.csv.gz of the same content keeps its bytes (another zlib may compress differently)
                    same = packed in there and packed not in other
                    plan.append((name, src, packed, _read(packed) if same else gzipped(data)))
                    continue
                if os.path.exists(dst) and not filecmp.cmp(src, dst, shallow=False) and not replace:
                    raise SystemExit(f"{dst} is already there with other contents: nothing copied "
                                     f"(pass --replace to overwrite it)")
                plan.append((name, src, dst, None))
        for name, src, dst, data in plan:
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            if data is None:
                shutil.copyfile(src, dst)
            else:       # by rename, so that a landing killed mid-write leaves no torn gzip under the real name
                with open(dst + ".tmp", "wb") as fh:
                    fh.write(data)
                os.replace(dst + ".tmp", dst)
        for path in stale:      # beside a metrics.csv.gz it would make the folder ambiguous to the readers
            os.remove(path)
        landed = sorted({name for name, *_ in plan})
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
