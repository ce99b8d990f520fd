"""The paper's mechanism tables (its Tables 1-7, Appendix B): each mechanism's alternatives (rows) crossed with
several combinations of the other mechanisms (columns); a cell is the normalised final score and area under the
curve, averaged over the table's tasks.

    python experiments/mechanism_tables.py --tables 1 --conventional ant --exploration trap-maze \
        --seeds 0 1 2 --out experiments/results/mechanisms

A cell is a set of mechanism tokens on top of EvoRainbow's preset for the task (its theta, noise magnitude and
tau_EA, its learner):
    mode:       parallel | rl_master (Supe-RL: the EA recentred on the RL actor) | ea_master (CEM-RL)
    individual: share (shared representation + linear heads) | private (whole actors)
    EA:         cem | pdga (PDERL) | bga (ERL-Re2's behaviour-level GA) | vga (ERL's vanilla GA)
    genetic:    the genetic soft update (absent: off)
    surrogate:  the critic H-step surrogate with generation control (absent: real evaluation only)
Cells shared between tables (EvoRainbow itself appears in most) are run once per task. Where jerl cannot run a
combination the cell says why (n/a): its EA-Master improves whole actors with CEM (CEM-RL's design), and B-GA
recombines linear heads (shared architecture only, as the paper's Table 4 marks it). EA-Master has no RL actor,
so its "genetic" cells run without the soft update (marked). Scores are normalised per task by the best cell run
on that task (the paper's normalisation), then averaged over the tasks of the table's group.

The paper's tasks are Ant and Push-Back (conventional) and Trap Maze and Large Maze (exploration): `--conventional
ant metaworld-push-back` adds jerl's MJX port of Push-Back (envs/metaworld_port.py; its XMLs come from the
metaworld package, or tools/metaworld_assets.py's copy where that is not installed).

Writes OUT/TASK/CELL/ (a jerl run folder per cell), OUT/tables.json and OUT/tables.md.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets, scores  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.logger import write_json  # noqa: E402
from jerl.train import train  # noqa: E402

MODES = {
    "parallel": {},
    "rl_master": dict(interaction=dict(mode="rl_master")),
    # n_grad is set to half the population once its size is known (cell_config)
    "ea_master": dict(interaction=dict(mode="ea_master", n_grad=1, inject_every=0, soft_update=False),
                      learner=dict(name="td3", use_pevfa=False), num_envs=0, warmup_frames=0),
}
EAS = {"cem": "cem", "pdga": "pdga", "bga": "bga", "vga": "ga"}


def _cells(*specs):
    return [frozenset(s.split("+")) for s in specs]


# table -> (task group, rows {label: tokens added}, columns [token sets]); the columns as the paper lists them.
TABLES = {
    1: ("all", {m: {m} for m in MODES},
        _cells("private+cem+genetic+surrogate", "share+cem", "share+cem+surrogate", "share+cem+genetic+surrogate")),
    2: ("conventional", {"shared": {"share"}, "private": {"private"}},
        _cells("ea_master+cem+genetic+surrogate", "parallel+cem+genetic+surrogate", "rl_master+cem+genetic+surrogate",
               "rl_master+pdga+genetic+surrogate")),
    3: ("exploration", {"shared": {"share"}, "private": {"private"}},
        _cells("ea_master+cem+genetic+surrogate", "parallel+cem+genetic+surrogate", "rl_master+cem+genetic+surrogate",
               "rl_master+pdga+genetic+surrogate")),
    4: ("all", {"CEM": {"cem"}, "PD-GA": {"pdga"}, "B-GA": {"bga"}, "V-GA": {"vga"}},
        _cells("ea_master+share+genetic+surrogate", "rl_master+share+genetic+surrogate",
               "rl_master+private+genetic+surrogate")),
    5: ("all", {"w/ genetic": {"genetic"}, "w/o genetic": set()},
        _cells("parallel+share+cem+surrogate", "rl_master+share+cem+surrogate", "rl_master+private+cem+surrogate",
               "rl_master+share+pdga+surrogate")),
    6: ("conventional", {"w/ surrogate": {"surrogate"}, "w/o surrogate": set()},
        _cells("parallel+share+cem+genetic", "rl_master+share+cem+genetic", "rl_master+private+cem+genetic",
               "rl_master+share+pdga+genetic")),
    7: ("exploration", {"w/ surrogate": {"surrogate"}, "w/o surrogate": set()},
        _cells("parallel+share+cem+genetic", "rl_master+share+cem+genetic", "rl_master+private+cem+genetic",
               "rl_master+share+pdga+genetic")),     # the paper's header repeats a column; its text lists these
}


def cell_name(tokens) -> str:
    order = list(MODES) + ["share", "private"] + list(EAS) + ["genetic", "surrogate"]
    return "+".join(t for t in order if t in tokens)


def cell_fields(tokens) -> tuple[dict | None, str]:
    """Config fields for a token set, or (None, reason) where jerl cannot run it."""
    tokens = set(tokens)
    mode = next((m for m in MODES if m in tokens), None)
    arch = next((a for a in ("share", "private") if a in tokens), None)
    ea = next((e for e in EAS if e in tokens), None)
    if None in (mode, arch, ea):
        raise ValueError(f"cell {sorted(tokens)} needs one mode {list(MODES)}, one of share/private and one EA "
                         f"{list(EAS)}")
    if mode == "ea_master" and (arch == "share" or ea != "cem"):
        return None, "n/a: jerl's EA-Master (CEM-RL's) improves whole actors sampled by CEM"
    if ea == "bga" and arch == "private":
        return None, "n/a: B-GA recombines the action columns of linear heads (shared architecture)"
    learner = dict(architecture="shared") if arch == "share" else dict(architecture="private", use_pevfa=False)
    fields = dict(learner=learner, ea=dict(name=EAS[ea]), interaction=dict(soft_update="genetic" in tokens),
                  surrogate=dict(source="critic", form="hstep") if "surrogate" in tokens else dict(source="none"))
    return presets.merge(fields, MODES[mode]), ""


def cell_config(env: str, tokens, frames: int, **overrides):
    """(Config, HParams) of one cell on one task, or (None, reason)."""
    fields, why = cell_fields(tokens)
    if fields is None:
        return None, why
    config, hp = presets.make("evorainbow", env, frames=frames, **presets.merge(fields, overrides))
    if config.interaction.mode == "ea_master":
        config = config.replace(interaction=dict(n_grad=max(1, config.ea.pop_size // 2)))
    ERL(config)          # validates the combination (and builds the env) before any run starts
    return config, hp


def table_cells(number: int) -> dict[tuple[str, str], frozenset]:
    """{(row label, column label): tokens} of a table."""
    _, rows, columns = TABLES[number]
    return {(r, cell_name(c)): frozenset(c | add) for r, add in rows.items() for c in columns}


def average(summaries: dict[str, dict[str, dict]], cells: dict, tasks) -> dict:
    """Per table cell, the mean over ``tasks`` of the normalised final score and AUC (``summaries``: {task:
    scores.summarise() over that task's runs, keyed by cell name}); a cell that did not run on a task is averaged
    over the tasks it ran on."""
    out = {}
    for key, tokens in cells.items():
        ran = [summaries[t][cell_name(tokens)] for t in tasks if cell_name(tokens) in summaries.get(t, {})]
        if ran:
            out[key] = {"final": float(np.mean([r["final_normalised"] for r in ran])),
                        "auc": float(np.mean([r["auc_normalised"] for r in ran])), "tasks": len(ran)}
    return out


def markdown(number: int, results: dict, skipped: dict) -> str:
    group, rows, columns = TABLES[number]
    cols = [cell_name(c) for c in columns]
    lines = [f"Table {number} ({group} tasks): final / AUC, normalised by the best run per task, mean over tasks",
             "", "| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in rows:
        row = []
        for c in cols:
            if (r, c) in results:
                v = results[(r, c)]
                tokens = table_cells(number)[(r, c)]
                note = " (no soft update)" if "ea_master" in tokens and "genetic" in tokens else ""
                row.append(f"{v['final']:.2f} / {v['auc']:.2f}{note}")
            else:
                row.append(skipped.get((r, c), "not run").split(":")[0])
        lines.append(f"| {r} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tables", type=int, nargs="+", default=[1], choices=sorted(TABLES))
    p.add_argument("--conventional", nargs="*", default=["ant"], help="tasks with informative rewards")
    p.add_argument("--exploration", nargs="*", default=["trap-maze", "large-maze"],
                   help="tasks with deceptive or sparse rewards")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--metric", choices=scores.METRICS, default="best")
    p.add_argument("--out", default="experiments/results/mechanisms")
    a = p.parse_args(argv)
    print("reproduce with: python experiments/mechanism_tables.py " + " ".join(shlex.quote(x) for x in sys.argv[1:]),
          flush=True)
    groups = {"conventional": a.conventional, "exploration": a.exploration,
              "all": a.conventional + a.exploration}
    needed: dict[str, set] = {}
    for n in a.tables:
        for tokens in table_cells(n).values():
            for env in groups[TABLES[n][0]]:
                needed.setdefault(env, set()).add(frozenset(tokens))

    summaries, skipped_by_name = {}, {}
    for env, cells in needed.items():
        dirs = {}
        for tokens in sorted(cells, key=cell_name):
            name = cell_name(tokens)
            config, hp = cell_config(env, tokens, a.frames)
            if config is None:
                skipped_by_name[name] = hp
                continue
            d = os.path.join(a.out, env, name)
            if not os.path.exists(os.path.join(d, "final.json")):
                train(config, hp, a.seeds, out_dir=d, progress=False)
            dirs[name] = d
        summaries[env] = scores.summarise(dirs, a.frames, a.metric) if dirs else {}

    report, md = {}, []
    for n in a.tables:
        cells = table_cells(n)
        results = average(summaries, cells, groups[TABLES[n][0]])
        skipped = {k: skipped_by_name[cell_name(t)] for k, t in cells.items() if cell_name(t) in skipped_by_name}
        report[n] = {"group": TABLES[n][0], "tasks": groups[TABLES[n][0]],
                     "cells": {f"{r} | {c}": v for (r, c), v in results.items()},
                     "skipped": {f"{r} | {c}": why for (r, c), why in skipped.items()}}
        md.append(markdown(n, results, skipped))
    write_json(os.path.join(a.out, "tables.json"), {"tables": report, "per_task": {
        t: {c: {k: v for k, v in s.items() if k != "curve"} for c, s in cs.items()} for t, cs in summaries.items()}})
    with open(os.path.join(a.out, "tables.md"), "w") as f:
        f.write("\n".join(md))
    print("\n".join(md))
    return report


if __name__ == "__main__":
    main()
