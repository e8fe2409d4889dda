#!/usr/bin/env python3
"""jumble's returns against DESPOT's, paired by world.

    tools/despot-baseline/paired.py JSON OUT [OUT ...]

JSON is the output of `jumble pomdp ... --worlds W --json`, where W was written by
`worlds.py OUT [OUT ...]` from the same DESPOT outputs in the same order: episode i of jumble
started in the rocks of DESPOT's run i (the observations each drew are their own). Prints both
means, the mean of the per-world differences (jumble minus DESPOT) with its standard error and
z, and the unpaired difference beside it.
"""
import json
import math
import sys

import worlds  # the same directory: one definition of a DESPOT run


def despot_returns(paths):
    returns = []
    for path in paths:
        text = open(path, encoding="utf-8", errors="replace").read()
        returns += [total for _, total in worlds.runs(text)]
    return returns


def mean_se(values):
    n = len(values)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, sd / math.sqrt(n), sd


def main(argv):
    if len(argv) < 2:
        sys.exit(__doc__)
    report = json.load(open(argv[0], encoding="utf-8"))
    if not report.get("given_worlds"):
        sys.exit(f"{argv[0]}: not a run with --worlds (given_worlds is not true)")
    ours = report["episode_returns"]
    theirs = despot_returns(argv[1:])
    if len(ours) > len(theirs):
        sys.exit(f"{len(ours)} episodes but {len(theirs)} DESPOT runs")
    theirs = theirs[: len(ours)]
    if len(ours) < 2:
        sys.exit("need at least 2 episodes")
    m_ours, se_ours, sd_ours = mean_se(ours)
    m_theirs, se_theirs, sd_theirs = mean_se(theirs)
    m, se, sd = mean_se([a - b for a, b in zip(ours, theirs)])
    print(f"worlds {len(ours)}")
    print(f"jumble {report['solver']}: {m_ours:.2f} +- {se_ours:.2f} (sd {sd_ours:.2f})")
    print(f"DESPOT: {m_theirs:.2f} +- {se_theirs:.2f} (sd {sd_theirs:.2f})")
    print(f"paired by world: {m:+.2f} +- {se:.2f} (sd {sd:.2f}), z {m / se:.2f}")
    unpaired = math.sqrt(se_ours**2 + se_theirs**2)
    print(f"unpaired: {m_ours - m_theirs:+.2f} +- {unpaired:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
