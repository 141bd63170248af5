"""What the real-clip benches share: one row per case, written as JSON with how many are ok."""
from __future__ import annotations

import argparse
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def run(doc: str, default_out: Path, measure_rows: Callable[[], list[dict[str, Any]]],
        line: Callable[[dict[str, Any]], str], argv: list[str] | None = None) -> int:
    """Parse ``--out``, measure the rows, write them (atomically) and print one line per row."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--out", type=Path, default=default_out)
    args = parser.parse_args(argv)
    logging.disable(logging.WARNING)
    rows = measure_rows()
    result = {"rows": rows, "ok": sum(r["ok"] for r in rows), "of": len(rows),
              "when": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)
    for r in rows:
        print(f"{line(r)}  {'ok' if r['ok'] else 'FAIL'}")
    print(f"{result['ok']} of {result['of']} ok; wrote {args.out}")
    return 0
