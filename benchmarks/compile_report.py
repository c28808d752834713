"""Where the test suite's time goes in JAX: tabulate the logs of ``pytest --compile-log PREFIX``.

    python -m pytest -q --compile-log /tmp/compiles          # one file per process: /tmp/compiles.gw0.jsonl, ...
    python benchmarks/compile_report.py /tmp/compiles.*.jsonl [--top 30]

Prints the seconds of each kind of event (tracing to a jaxpr, lowering to MLIR, XLA's backend compile, loading
from the persistent compilation cache), then per test module, then the largest single events with the test that
paid them. A notebook's kernel is a process of its own and logs nothing here.
"""

from __future__ import annotations

import argparse
import collections
import json


def load(paths: list[str]) -> list[dict]:
    rows = []
    for path in paths:
        with open(path) as f:
            rows += [json.loads(line) for line in f if line.strip()]
    return rows


def report(rows: list[dict], top: int = 30) -> str:
    events = sorted({r["event"] for r in rows})
    by_event = collections.Counter()
    by_module = collections.defaultdict(collections.Counter)
    for r in rows:
        by_event[r["event"]] += r["seconds"]
        by_module[r["test"].split("::")[0]][r["event"]] += r["seconds"]
    out = [f"{len(rows)} events, {len({r['worker'] for r in rows})} processes", ""]
    out.append(f"{'event':40} {'seconds':>9} {'count':>6}")
    for e in events:
        out.append(f"{e:40} {by_event[e]:9.1f} {sum(r['event'] == e for r in rows):6d}")
    out += ["", f"{'test module':44} " + " ".join(f"{e[:14]:>14}" for e in events)]
    for module, c in sorted(by_module.items(), key=lambda kv: -sum(kv[1].values())):
        out.append(f"{module[:44]:44} " + " ".join(f"{c[e]:14.1f}" for e in events))
    out += ["", f"largest {top} events", f"{'seconds':>8} {'worker':6} {'event':32} {'function':24} test"]
    for r in sorted(rows, key=lambda r: -r["seconds"])[:top]:
        out.append(f"{r['seconds']:8.1f} {r['worker']:6} {r['event'][:32]:32} {r['fun'][:24]:24} {r['test']}")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", help="the PREFIX.<worker>.jsonl files of one run")
    p.add_argument("--top", type=int, default=30, help="how many of the largest events to list")
    args = p.parse_args(argv)
    print(report(load(args.logs), args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
