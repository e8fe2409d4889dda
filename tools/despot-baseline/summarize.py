#!/usr/bin/env python3
"""Mean and standard error of DESPOT's per-run discounted returns, and its real time per step.

    tools/despot-baseline/summarize.py OUT [OUT ...] [--wall-s S ...]

Each OUT is the stdout of one `rock_sample ... --runs N` (every run prints "Total discounted
reward = X" and "Simulation terminated in N steps"). DESPOT's own summary line divides the
variance by n; this uses n - 1. --wall-s gives each file's elapsed seconds (from `time`), for
the real time per step.
"""
import math
import re
import sys


def main(argv):
    files, walls = [], []
    it = iter(argv)
    for a in it:
        if a == "--wall-s":
            walls.append(float(next(it)))
        else:
            files.append(a)
    if not files:
        sys.exit(__doc__)
    returns, steps = [], 0
    for f in files:
        text = open(f, encoding="utf-8", errors="replace").read()
        returns += [float(x) for x in re.findall(r"Total discounted reward = (\S+)", text)]
        steps += sum(int(x) for x in re.findall(r"Simulation terminated in (\d+) steps", text))
    n = len(returns)
    if n < 2:
        sys.exit(f"{n} runs found in {files}: need at least 2")
    mean = sum(returns) / n
    sd = math.sqrt(sum((r - mean) ** 2 for r in returns) / (n - 1))
    print(f"runs {n}, discounted return {mean:.2f} +- {sd / math.sqrt(n):.2f} (sd {sd:.2f}), "
          f"steps {steps} ({steps / n:.1f} per run)")
    if walls:
        # The files ran side by side: each file's steps over its own elapsed time.
        print(f"real time per step: {sum(walls) / steps * 1e3:.1f} ms "
              f"(elapsed {', '.join(f'{w:.0f}' for w in walls)} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
