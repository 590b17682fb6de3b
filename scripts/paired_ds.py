#!/usr/bin/env python3
"""Paired driving-score difference between closed-loop evaluations.

    scripts/paired_ds.py A [A2 ...] -- B [B2 ...]

Each argument is a closed-loop result file: a route summary with a
`routes` list (`bkd eval`'s `closed_loop/results.json`, the copies under
docs/results/*/) or an `eval.json` (its `closed_loop.routes`). Several
files on one side are averaged route by route (e.g. three seeds). Routes
are matched by id and must have the same route seed on both sides. Prints
the mean DS of each side, the mean of the per-route differences A − B,
its standard error (sample standard deviation / sqrt(routes)) and the
ratio of the two. Standard library only.
"""

import json
import math
import sys


def routes(path):
    with open(path) as f:
        d = json.load(f)
    if "routes" not in d and isinstance(d.get("closed_loop"), dict):
        d = d["closed_loop"]
    if "routes" not in d:
        sys.exit(f"{path}: no `routes` list (nor `closed_loop.routes`)")
    # a route summary's routes say `score`, eval.json's `driving_score`
    return {r["id"]: {"seed": r["seed"], "score": r.get("score", r.get("driving_score"))} for r in d["routes"]}


def side(paths):
    sets = [routes(p) for p in paths]
    ids = set(sets[0])
    for p, s in zip(paths, sets):
        if set(s) != ids:
            sys.exit(f"{p}: other route ids than {paths[0]}")
        for i in ids:
            if s[i]["seed"] != sets[0][i]["seed"]:
                sys.exit(f"{p}: route {i} has another seed than in {paths[0]}")
    return {i: (sets[0][i]["seed"], sum(s[i]["score"] for s in sets) / len(sets)) for i in ids}


def main(argv):
    if "--" not in argv or argv.index("--") in (0, len(argv) - 1):
        sys.exit(__doc__)
    k = argv.index("--")
    a, b = side(argv[:k]), side(argv[k + 1 :])
    if set(a) != set(b):
        sys.exit("the two sides hold other route ids")
    for i in a:
        if a[i][0] != b[i][0]:
            sys.exit(f"route {i}: the two sides drove other route seeds")
    ids = sorted(a)
    d = [a[i][1] - b[i][1] for i in ids]
    n = len(d)
    mean = sum(d) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / (n - 1)) if n > 1 else float("nan")
    se = sd / math.sqrt(n)
    ma = sum(a[i][1] for i in ids) / n
    mb = sum(b[i][1] for i in ids) / n
    print(f"routes {n}: A {ma:.1f}, B {mb:.1f}, A - B {mean:+.1f}, SE {se:.1f} ({mean / se:+.1f} SE)")


if __name__ == "__main__":
    main(sys.argv[1:])
