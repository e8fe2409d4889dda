#!/usr/bin/env python3
"""The table of a PPGI sweep: one row per setting, one pair of columns per sweep directory.

    tools/ppgi-sweep/summarize.py DIR [DIR ...]

Each DIR holds the NAME.json files `sweep.sh` wrote for one problem and budget (the output of
`jumble pomdp --json`). A row gives, per directory, the mean discounted return with its
standard error, the steps per episode and the passes per step (mean / median), and the
difference to the directory's `base` run with the standard error of that difference. Episode i
of a seed starts from the same world in every run of that seed, so when both reports list their
episodes' returns (`episode_returns`) the difference is paired by world (marked "paired": the
standard error of the per-world differences, which leaves out how hard the worlds were);
otherwise the two means are treated as independent. Printed as a Markdown table, settings in
the order the first directory ran them.
"""
import json
import math
import os
import sys


REQUIRED = ("problem", "budget_ms", "episodes", "seed", "mean_return", "stderr", "steps",
            "sims_per_step", "iterations")


def load(directory):
    runs = {}
    try:
        names = sorted(
            (f for f in os.listdir(directory) if f.endswith(".json")),
            key=lambda f: os.path.getmtime(os.path.join(directory, f)),
        )
    except OSError as error:
        sys.exit(f"{directory}: cannot read the sweep directory ({error.strerror})")
    for f in names:
        path = os.path.join(directory, f)
        try:
            with open(path, encoding="utf-8") as handle:
                run = json.load(handle)
        except (OSError, ValueError) as error:
            sys.exit(f"{path}: not a `jumble pomdp --json` report ({error})")
        missing = [k for k in REQUIRED if not isinstance(run, dict) or k not in run]
        if missing:
            sys.exit(f"{path}: not a `jumble pomdp --json` report (no {', '.join(missing)})")
        runs[f[: -len(".json")]] = run
    return runs


def title(run):
    return f"{run['problem']}, {run['budget_ms']} ms, {run['episodes']} episodes, seed {run['seed']}"


def cell(run, base):
    mean, se = run["mean_return"], run["stderr"]
    steps = run["steps"] / run["episodes"]
    passes = f"{run['sims_per_step']:.0f} / {run['iterations']['median']:.0f}"
    text = f"{mean:.2f} ± {se:.2f} | {steps:.1f} | {passes}"
    if base is not None and base is not run:
        text += f" | {difference(run, base)}"
    else:
        text += " | "
    return text


def difference(run, base):
    """The run's mean return less the base's, with its standard error."""
    diff = run["mean_return"] - base["mean_return"]
    mine, theirs = run.get("episode_returns"), base.get("episode_returns")
    paired = (
        mine is not None
        and theirs is not None
        and len(mine) == len(theirs) > 1
        and run["seed"] == base["seed"]
        and run["problem"] == base["problem"]
    )
    if not paired:
        return f"{diff:+.2f} ± {math.hypot(run['stderr'], base['stderr']):.2f}"
    d = [a - b for a, b in zip(mine, theirs)]
    n = len(d)
    m = sum(d) / n
    se = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1) / n)
    return f"{diff:+.2f} ± {se:.2f} paired"


def main(argv):
    if not argv:
        sys.exit(__doc__)
    sweeps = [(d, load(d)) for d in argv]
    for directory, runs in sweeps:
        if not runs:
            sys.exit(f"{directory}: no .json reports")
    names = list(sweeps[0][1])
    for _, runs in sweeps[1:]:
        names += [n for n in runs if n not in names]
    header = "| setting |"
    rule = "|---|"
    for _, runs in sweeps:
        first = next(iter(runs.values()))
        header += f" {title(first)}: return | steps per episode | passes per step (mean / median) | against base |"
        rule += "---|---|---|---|"
    print(header)
    print(rule)
    for name in names:
        row = f"| {name} |"
        for _, runs in sweeps:
            run = runs.get(name)
            row += f" {cell(run, runs.get('base'))} |" if run else " | | | |"
        print(row)


if __name__ == "__main__":
    main(sys.argv[1:])
