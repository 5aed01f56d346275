#!/usr/bin/env python3
"""Compare two benchmark ``results.json`` files field by field, timing fields left out.

    python scripts/compare_results.py BEFORE/results.json AFTER/results.json [--ignore REGEX ...]

Every leaf (number, string, bool, null) is compared exactly, by its path
(``sites.site1.trials[3].E_t_mm``). Fields that measure time or name where the run
happened differ from run to run by nature and are skipped: keys ``seconds``,
``*_seconds``, ``started``/``finished``, ``mean_s``/``median_s``/``prepare_s``/``register_s``
(and their suffixed forms), stage timings (``.stages.``), the top-level speed-ups and
absolute file paths; add more with ``--ignore``. Exit 0 when no compared field differs,
1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

#: the leaf key of a field that measures time (not a configured duration such as
#: ``navigation_duration_s``, which is compared)
TIMING_KEY = re.compile(r"^(seconds|\w+_seconds|started|finished|(mean|median|prepare|register)_s\w*)$")
#: a path through a table of stage timings (``rows.ours[3].stages.icp``)
TIMING_PATH = re.compile(r"\.stages\.|^speedup")


def leaves(obj: Any, path: str = "") -> dict[str, Any]:
    """Flatten ``obj`` to ``{path: leaf}``."""
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(leaves(v, f"{path}.{k}" if path else str(k)))
        return out
    if isinstance(obj, list):
        out = {}
        for i, v in enumerate(obj):
            out.update(leaves(v, f"{path}[{i}]"))
        return out
    return {path: obj}


def skipped(path: str, value: Any, ignore: list[re.Pattern[str]]) -> bool:
    last = re.sub(r"\[\d+\]$", "", path.rsplit(".", 1)[-1])
    if TIMING_KEY.search(last) or TIMING_PATH.search(path):
        return True
    if isinstance(value, str) and value.startswith("/"):
        return True  # an absolute path: where the run happened, not what it found
    return any(p.search(path) for p in ignore)


def compare(before: Any, after: Any, ignore: list[re.Pattern[str]]) -> tuple[int, int, list[str]]:
    """(fields compared, fields skipped, differences as text lines)."""
    a, b = leaves(before), leaves(after)
    diffs, compared, skipped_n = [], 0, 0
    for path in sorted(set(a) | set(b)):
        va, vb = a.get(path, "<missing>"), b.get(path, "<missing>")
        if skipped(path, va if path in a else vb, ignore):
            skipped_n += 1
            continue
        compared += 1
        if va != vb and not (isinstance(va, float) and isinstance(vb, float) and va != va and vb != vb):
            diffs.append(f"{path}: {va!r} -> {vb!r}")
    return compared, skipped_n, diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--ignore", action="append", default=[], metavar="REGEX",
                    help="also skip fields whose path matches REGEX (repeatable)")
    ap.add_argument("--max-lines", type=int, default=40, help="differences printed at most")
    args = ap.parse_args(argv)
    before = json.loads(args.before.read_text())
    after = json.loads(args.after.read_text())
    compared, skipped_n, diffs = compare(before, after, [re.compile(p) for p in args.ignore])
    print(f"{args.before} vs {args.after}: {compared} fields compared, {skipped_n} timing/path "
          f"fields skipped, {len(diffs)} differ")
    for line in diffs[: args.max_lines]:
        print("  " + line)
    if len(diffs) > args.max_lines:
        print(f"  ... and {len(diffs) - args.max_lines} more")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
