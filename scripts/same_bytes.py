#!/usr/bin/env python3
"""Compare two experiment (or any run) folders file by file.

    scripts/same_bytes.py A B [--show N]

Every file present in both is compared by SHA-256. For the files that
differ, JSON and JSON-lines files are compared value by value and the
paths of the differing values are listed (list indices folded to [*]), so
that a difference in timing or paths is told apart from a difference in
results; other files are listed by name. Files present on one side only
are listed too (their names may carry a process id or a time, as the
TensorBoard event files and the lock files do).

Exit status 0 when every file present on both sides is equal, 1 otherwise.
Standard library only.
"""

import argparse
import hashlib
import json
import os
import re
import sys


def files(root):
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            p = os.path.join(d, n)
            out[os.path.relpath(p, root)] = p
    return out


def sha(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def value_diffs(a, b, prefix=""):
    """Paths at which two JSON values differ (list indices as [*])."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = set()
        for k in set(a) | set(b):
            p = f"{prefix}.{k}" if prefix else k
            if k not in a or k not in b:
                out.add(p + " (one side only)")
            else:
                out |= value_diffs(a[k], b[k], p)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return {f"{prefix} (lengths {len(a)} and {len(b)})"}
        out = set()
        for x, y in zip(a, b):
            out |= value_diffs(x, y, prefix + "[*]")
        return out
    return set() if a == b else {prefix or "(value)"}


def json_diffs(pa, pb):
    """Differing value paths of two JSON or JSON-lines files, or None when
    a file does not parse."""
    try:
        with open(pa) as fa, open(pb) as fb:
            ta, tb = fa.read(), fb.read()
        if pa.endswith(".jsonl"):
            la = [json.loads(x) for x in ta.splitlines() if x.strip()]
            lb = [json.loads(x) for x in tb.splitlines() if x.strip()]
            return value_diffs(la, lb)
        return value_diffs(json.loads(ta), json.loads(tb))
    except (ValueError, UnicodeDecodeError):
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--show", type=int, default=12, help="value paths shown per file")
    args = ap.parse_args()
    fa, fb = files(args.a), files(args.b)
    both = sorted(set(fa) & set(fb))
    only_a = sorted(set(fa) - set(fb))
    only_b = sorted(set(fb) - set(fa))
    differ = [k for k in both if sha(fa[k]) != sha(fb[k])]
    print(f"{len(both)} files on both sides: {len(both) - len(differ)} equal, {len(differ)} differ")
    for k in differ:
        d = json_diffs(fa[k], fb[k]) if re.search(r"\.jsonl?$", k) else None
        if d is None:
            print(f"  differs: {k}")
        else:
            shown = sorted(d)[: args.show]
            more = f" (+{len(d) - len(shown)} more)" if len(d) > len(shown) else ""
            print(f"  differs: {k}: {', '.join(shown)}{more}")
    for name, side in (("A", only_a), ("B", only_b)):
        for k in side:
            print(f"  only in {name}: {k}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
