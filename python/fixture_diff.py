"""Compares two fixture directories value by value (issue 19).

    python3 python/fixture_diff.py OLD_DIR NEW_DIR [--golden-may-move OP ...]

Every fixture file `<op>.json` of both directories is walked case by case. A case's
fields split into two kinds:

- **golden values**: everything but `f32_tolerance` and `f32_unstable` (inputs,
  cotangents, outputs, gradients, flags, names, the group's parameters and f64
  tolerances). The report gives, per op, how many numbers moved and the largest
  absolute and relative change;
- **float32 allowances**: `f32_tolerance` (per tensor, how many allowances moved, and
  the ratio new/old over the moved ones: median, max and min; allowances leaving or
  reaching the underflow floor `2⁻¹²⁶`, a bound of 0, are counted apart) and
  `f32_unstable` (the number of exempt elements before and after, per tensor).

The exit status is 1 if a golden value moved in an op not named by `--golden-may-move`
(or a file, case or tensor appeared or disappeared), else 0. `MANIFEST.json` is skipped
(its hashes follow the files).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

F32_FIELDS = ("f32_tolerance", "f32_unstable")


def numbers(value, path=""):
    """(path, number) pairs of every number in a JSON value, and (path, other) leaves."""
    if isinstance(value, dict):
        for k in sorted(value):
            yield from numbers(value[k], f"{path}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from numbers(v, f"{path}[{i}]")
    else:
        yield path, value


def as_number(v):
    """A JSON number, or one of the fixture format's spelled-out non-finite values."""
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return float(v)
    if v in ("NaN", "Infinity", "-Infinity", "nan", "inf", "-inf"):
        return float(v.replace("Infinity", "inf"))
    return None


def golden_part(case):
    return {k: v for k, v in case.items() if k not in F32_FIELDS}


def allowance_values(entry):
    """The allowance numbers of one `f32_tolerance` entry, flat, and whether uniform."""
    if entry.get("atol") is not None:
        return [as_number(entry["atol"])], True
    return [as_number(x) for x in entry["allowed"]["data"]], False


def compare_file(old, new, report):
    """Appends to `report` and returns the golden changes of one op: a list of
    (where, old, new)."""
    golden = []
    og, ng = old["test_groups"], new["test_groups"]
    if len(og) != len(ng):
        golden.append(("test_groups", len(og), len(ng)))
        return golden
    ratios = {}
    unstable = {}
    for gi, (a, b) in enumerate(zip(og, ng)):
        ga = {k: v for k, v in a.items() if k != "cases"}
        gb = {k: v for k, v in b.items() if k != "cases"}
        for (p, x), (q, y) in zip(numbers(ga, f"group {gi}"), numbers(gb, f"group {gi}")):
            if p != q or x != y:
                golden.append((p, x, y))
        if len(a["cases"]) != len(b["cases"]):
            golden.append((f"group {gi} cases", len(a["cases"]), len(b["cases"])))
            continue
        for ca, cb in zip(a["cases"], b["cases"]):
            where = f"case {ca['id']} ({ca['name']})"
            la = list(numbers(golden_part(ca), where))
            lb = list(numbers(golden_part(cb), where))
            if [p for p, _ in la] != [p for p, _ in lb]:
                golden.append((where + " structure", len(la), len(lb)))
                continue
            for (p, x), (_, y) in zip(la, lb):
                if x != y:
                    golden.append((p, x, y))
            ta, tb = ca.get("f32_tolerance", {}), cb.get("f32_tolerance", {})
            if sorted(ta) != sorted(tb):
                golden.append((where + " f32_tolerance tensors", sorted(ta), sorted(tb)))
            for name in sorted(set(ta) & set(tb)):
                va, _ = allowance_values(ta[name])
                vb, _ = allowance_values(tb[name])
                if len(va) == 1 and len(vb) > 1:
                    va = va * len(vb)
                if len(vb) == 1 and len(va) > 1:
                    vb = vb * len(va)
                r = ratios.setdefault(name, [])
                for x, y in zip(va, vb):
                    if x == 0.0 and y == 0.0:
                        continue
                    r.append((x, y))
            ua, ub = ca.get("f32_unstable", {}), cb.get("f32_unstable", {})
            for name in set(ua) | set(ub):
                u = unstable.setdefault(name, [0, 0])
                u[0] += len(ua.get(name, []))
                u[1] += len(ub.get(name, []))
    for name in sorted(set(ratios) | set(unstable)):
        pairs = ratios.get(name, [])
        line = f"  {name}: "
        if pairs:
            # An allowance at the underflow floor (2^-126: a bound of 0) gives no
            # meaningful ratio: counted apart.
            floor = 1.2e-38  # 2^-126 rounded up to two digits, as the fixtures write it
            moved = [(x, y) for x, y in pairs if x != y]
            from_floor = [p for p in moved if p[0] <= floor]
            to_floor = [p for p in moved if p[1] <= floor and p[0] > floor]
            rest = [y / x for x, y in moved if x > floor and y > floor]
            line += f"{len(moved)} of {len(pairs)} allowances moved"
            if rest:
                line += (
                    f"; new/old over the moved ones: median {statistics.median(rest):.3g}, "
                    f"max {max(rest):.3g}, min {min(rest):.3g}"
                )
            if from_floor:
                line += f"; {len(from_floor)} from 0 (the underflow floor) to up to {max(y for _, y in from_floor):.2g}"
            if to_floor:
                line += f"; {len(to_floor)} from up to {max(x for x, _ in to_floor):.2g} to 0"
        if name in unstable:
            a, b = unstable[name]
            line += f"; exempt elements {a} -> {b}"
        report.append(line)
    return golden


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--golden-may-move", nargs="*", default=[], metavar="OP")
    args = ap.parse_args()
    names = sorted(p.name for p in args.old.glob("*.json") if p.name != "MANIFEST.json")
    names_new = sorted(p.name for p in args.new.glob("*.json") if p.name != "MANIFEST.json")
    bad = False
    if names != names_new:
        print(f"fixture files differ: {sorted(set(names) ^ set(names_new))}")
        bad = True
    for name in sorted(set(names) & set(names_new)):
        old = json.loads((args.old / name).read_text())
        new = json.loads((args.new / name).read_text())
        op = old["op"].replace("-", "_")
        report = []
        golden = compare_file(old, new, report)
        if not golden and not any(_changed(r) for r in report):
            continue
        print(f"{op}:")
        if golden:
            diffs = [(abs(y - x), abs(y - x) / max(abs(x), abs(y)), w) for w, x, y in golden if as_number(x) is not None and as_number(y) is not None for x, y in [(as_number(x), as_number(y))]]
            other = [g for g in golden if as_number(g[1]) is None or as_number(g[2]) is None]
            allowed = op in args.golden_may_move
            print(f"  golden values moved: {len(golden)} ({'allowed' if allowed else 'NOT ALLOWED'})")
            if diffs:
                a = max(diffs)
                r = max(diffs, key=lambda d: d[1])
                print(f"  largest absolute change {a[0]:.3g} at {a[2]}; largest relative {r[1]:.3g} at {r[2]}")
            for w, x, y in other[:5]:
                print(f"  non-numeric change at {w}: {x!r} -> {y!r}")
            bad |= not allowed
        for line in report:
            print(line)
    print("golden values: " + ("UNEXPECTED CHANGES" if bad else "unchanged outside --golden-may-move"))
    return 1 if bad else 0


def _changed(line):
    """Whether a report line shows a moved allowance or a changed exempt count."""
    if "allowances moved" in line and not line.split(": ", 1)[1].startswith("0 of"):
        return True
    if "exempt elements " in line:
        a, b = line.split("exempt elements ")[1].split(" -> ")
        return a.strip() != b.strip()
    return False


if __name__ == "__main__":
    sys.exit(main())
