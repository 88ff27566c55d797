"""Fuzz the codec with many seeded hostile messages; prints cases tried and outcomes per kind.

Run: flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/fuzz_codec.py --cases 200000
Every case must decode to a dict or raise a typed CodecError; anything else is a bug (exit 1).
"""

import argparse
import collections
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "services"))
from fuzz import cases  # noqa: E402

from services.codec import CodecError, unpack  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=12345)
    args = p.parse_args()
    outcomes: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    untyped = []
    t0 = time.perf_counter()
    for i, (kind, data) in enumerate(cases(args.seed, args.cases)):
        try:
            unpack(data)
            outcomes[kind]["ok"] += 1
        except CodecError as e:
            outcomes[kind][type(e).__name__] += 1
        except Exception as e:  # a bug: report it with the case to reproduce
            untyped.append({"case": i, "kind": kind, "error": repr(e), "bytes": data[:64].hex()})
        if (i + 1) % 50_000 == 0:
            print(f"  {i + 1} cases ...", flush=True)
    seconds = time.perf_counter() - t0
    print(f"codec fuzz: {args.cases} cases, seed {args.seed}, {seconds:.1f} s "
          f"({args.cases / seconds:,.0f} cases/s, 2-core Xeon, shared)")  # fmt: skip
    for kind, counts in sorted(outcomes.items()):
        print(f"  {kind:<13} {dict(counts)}")
    print(f"untyped failures: {len(untyped)}")
    if untyped:
        print(json.dumps(untyped[:10], indent=1))
    return 1 if untyped else 0


if __name__ == "__main__":
    raise SystemExit(main())
