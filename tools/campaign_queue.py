"""The campaign's queue lines that are still to run, in their order: a device slice's queue, without hand-picking.

    python tools/campaign_queue.py tools/sparse-maze-1m.queue tools/minatar-1m.queue --skip 'ant-maze$' > am.queue

A line is done when a run of its name is landed under RESULTS (default experiments/results, any family; the
`superseded` folder is left out) and its final.json shows every seed at the config's frames. A landed run short of
them (a seed cut off, or no final.json: a run paused when the device time ran out) is partial and is printed again,
since a run cannot be resumed in a later session. `--skip REGEX` leaves out the lines whose name matches (the
release-loop runs that need more than a session, or runs to leave for later). The lines go to stdout, unchanged,
in the order of the queues given; what was left out, and why, goes to stderr. A slice on a bare machine runs what
its queue file says, so this is how a session's queue is made from what has landed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys


def landed_runs(results: str) -> dict[str, str]:
    """{run name: 'done' | 'partial'} for every run folder (one with a config.json) under ``results``, outside
    ``superseded``. A name landed in two places counts as done if either is done."""
    found: dict[str, str] = {}
    for root, dirs, files in os.walk(results):
        dirs[:] = sorted(d for d in dirs if d != "superseded")
        if "config.json" not in files:
            continue
        name = os.path.basename(root)
        status = "partial"
        if "final.json" in files:
            frames = json.load(open(os.path.join(root, "config.json")))["config"]["frames"]
            reached = json.load(open(os.path.join(root, "final.json"))).get("frames", [])
            if reached and min(reached) >= frames:
                status = "done"
        if found.get(name) != "done":
            found[name] = status
    return found


def pending(queues: list[str], results: str, skip: str | None = None) -> tuple[list[str], list[str]]:
    """The queue lines still to run, and a line of report for each line left out or run again."""
    landed = landed_runs(results)
    lines, report = [], []
    for queue in queues:
        for line in open(queue):
            if not line.strip():
                continue
            name = line.split()[0]
            status = landed.get(name)
            if status == "done":
                report.append(f"{name}: done (landed)")
            elif skip and re.search(skip, name):
                report.append(f"{name}: skipped (--skip)")
            else:
                if status == "partial":
                    report.append(f"{name}: partial, run again")
                lines.append(line.rstrip("\n"))
    return lines, report


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("queues", nargs="+")
    p.add_argument("--results", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                                     "experiments", "results"))
    p.add_argument("--skip", help="leave out the lines whose name matches this regular expression")
    a = p.parse_args(argv)
    for q in a.queues:
        if not os.path.isfile(q):
            p.error(f"queue {q!r} does not exist")
    if a.skip:
        try:
            re.compile(a.skip)
        except re.error as e:
            p.error(f"--skip {a.skip!r} is not a regular expression: {e}")
    lines, report = pending(a.queues, a.results, a.skip)
    for line in report:
        print(line, file=sys.stderr)
    print(f"{len(lines)} line(s) to run", file=sys.stderr)
    for line in lines:
        print(line)


if __name__ == "__main__":
    main()
