"""Run frtc's benchmarks: ``python -m benchmarks.run [names...] [--quick]``.

Every ``benchmarks/bench_<name>.py`` exposes ``main() -> dict``: it prints a readable
summary and returns its figures (rates measured as ratios against a baseline in the same
process). This harness imports them, runs the selected ones (all by default, by ``<name>``
or ``bench_<name>``), prints one summary table and writes
``benchmarks/results/<name>.json`` (figures plus the machine and the time).

``--quick`` sets ``FRTC_BENCH_QUICK=1``: each benchmark then uses its small size (for
trying a change, not for reporting). A failing benchmark is reported and the others still
run; the exit status is 1 when any failed.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_DIR = BENCH_DIR / "results"
QUICK_ENV = "FRTC_BENCH_QUICK"


def is_quick(argv: Sequence[str] | None = None) -> bool:
    """True when a benchmark should use its small size (``--quick`` or ``FRTC_BENCH_QUICK=1``)."""
    args = sys.argv[1:] if argv is None else argv
    return "--quick" in args or os.environ.get(QUICK_ENV) == "1"


def discover() -> list[str]:
    """Names of all benchmarks (``bench_<name>.py`` -> ``<name>``), sorted."""
    return sorted(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))


def select(requested: Sequence[str], available: Sequence[str]) -> list[str]:
    """The benchmarks to run; an unknown name exits with the list of known ones."""
    if not requested:
        return list(available)
    chosen = []
    for name in requested:
        short = name.removeprefix("bench_").removesuffix(".py")
        if short not in available:
            raise SystemExit(f"unknown benchmark {name!r}; available: {', '.join(available)}")
        chosen.append(short)
    return chosen


def run_one(name: str) -> dict[str, Any]:
    """Import ``benchmarks.bench_<name>`` and call its ``main()``; returns a result record."""
    started = time.time()
    record: dict[str, Any] = {"benchmark": name, "started": started, "quick": is_quick([])}
    try:
        module = importlib.import_module(f"benchmarks.bench_{name}")
        figures = module.main()
        if not isinstance(figures, dict):
            raise TypeError(f"bench_{name}.main() returned {type(figures).__name__}, not dict")
        record.update(status="ok", figures=figures)
    except Exception as exc:
        traceback.print_exc()
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    record["wall_s"] = round(time.time() - started, 2)
    record["machine"] = machine()
    return record


def machine() -> dict[str, Any]:
    """Where the figures were measured."""
    return {
        "host": platform.node(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "git": _git_revision(),
    }


def write_result(record: dict[str, Any], results_dir: Path = RESULTS_DIR) -> Path:
    """Write ``results_dir/<name>.json`` and return its path."""
    results_dir.mkdir(parents=True, exist_ok=True)
    path = results_dir / f"{record['benchmark']}.json"
    path.write_text(json.dumps(record, indent=2, default=_jsonable) + "\n")
    return path


def summary(records: Sequence[dict[str, Any]]) -> str:
    """One block per benchmark: status, wall time and its top-level figures."""
    lines = []
    for rec in records:
        lines.append(f"== {rec['benchmark']}: {rec['status']} ({rec['wall_s']} s)")
        if rec["status"] != "ok":
            lines.append(f"   {rec['error']}")
            continue
        for key, value in rec["figures"].items():
            if not isinstance(value, dict | list):
                lines.append(f"   {key:<40} {_fmt(value)}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line, run the benchmarks, print and save their results."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="small sizes, for trying changes")
    args = parser.parse_args(argv)
    if args.quick:
        os.environ[QUICK_ENV] = "1"
    records = []
    for name in select(args.names, discover()):
        print(f"\n### benchmark {name}", flush=True)
        record = run_one(name)
        print(f"results: {write_result(record)}", flush=True)
        records.append(record)
    print("\n" + summary(records))
    return 0 if all(r["status"] == "ok" for r in records) else 1


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def _git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=BENCH_DIR,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except OSError:
        return None
    return out.stdout.strip() or None


if __name__ == "__main__":
    sys.exit(main())
