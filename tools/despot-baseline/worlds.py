#!/usr/bin/env python3
"""The worlds of DESPOT's RockSample runs, for `jumble pomdp --worlds`.

    tools/despot-baseline/worlds.py OUT [OUT ...] > worlds.txt

Each OUT is the stdout of one `rock_sample ... --runs N`. Every run ("Round") prints its
initial state as a board in which rock i shows as `i$` (good) or `iX` (bad); each run becomes
one line of one character per rock, rock 0 first, `1` good and `0` bad, in the order of the
files and their runs. A run whose board names no rock, or names a rock twice, is an error: the
output is not what this expects.
"""
import re
import sys


def runs(text):
    """(initial board, total discounted reward) of every finished run in one DESPOT output, in
    order; the one definition of a run that `paired.py` shares, so the two stay aligned."""
    for round_text in re.split(r"#+ Round \d+ #+", text)[1:]:
        board = re.search(r"Initial state:\s*\n(.*?)\n\s*\n", round_text, re.S)
        total = re.search(r"Total discounted reward = (\S+)", round_text)
        if board is not None and total is not None:
            yield board.group(1), float(total.group(1))


def main(argv):
    if not argv:
        sys.exit(__doc__)
    for path in argv:
        text = open(path, encoding="utf-8", errors="replace").read()
        count = 0
        for board, _ in runs(text):
            rocks = {}
            for rock, kind in re.findall(r"(\d+)([$X])", board):
                if int(rock) in rocks:
                    sys.exit(f"{path}: run {count}: rock {rock} shown twice")
                rocks[int(rock)] = kind == "$"
            if not rocks or sorted(rocks) != list(range(len(rocks))):
                sys.exit(f"{path}: run {count}: rocks {sorted(rocks)} are not 0..k-1")
            print("".join("1" if rocks[i] else "0" for i in range(len(rocks))))
            count += 1
        if count == 0:
            sys.exit(f"{path}: no finished run with an initial state")
        print(f"{path}: {count} runs", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
