"""Shared pieces of the benchmark scripts: repeated timing, medians, a table, and the
comparison against a saved baseline in the same run.

Every script takes `--repeat N`, `--save FILE` (write this run's figures as JSON) and
`--baseline FILE` (print each figure's ratio to the baseline's; > 1 is slower). Figures
are medians (and p95 where asked): the machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path


def arguments(description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--repeat", type=int, default=5, help="runs per measurement (median)")
    parser.add_argument("--save", type=Path, help="write the figures to this JSON file")
    parser.add_argument("--baseline", type=Path, help="compare against figures saved earlier")
    return parser


def seed_list(text: str) -> list[int]:
    """Seeds as --seeds writes them: "1-20", "3,7,9-12"."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.strip().partition("-")
        seeds.extend(range(int(low), int(high or low) + 1))
    return seeds


def changed_runs(rows: list[dict], baseline: dict, key: tuple[str, ...]) -> list[str]:
    """Lines naming every run whose class differs from the baseline's run of the same
    `key` fields (a saved JSON with "runs"), and the runs only one side has."""
    def keyed(runs):
        return {tuple(r.get(k) for k in key): r["class"] for r in runs}

    now, before = keyed(rows), keyed(baseline.get("runs", []))
    lines = [f"{' '.join(map(str, k))}: {before[k]} -> {now[k]}"
             for k in now if k in before and before[k] != now[k]]
    lines += [f"{' '.join(map(str, k))}: new run, {now[k]}" for k in now if k not in before]
    return lines


def median_time(fn: Callable[[], object], repeat: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


class Report:
    """Rows of named figures; prints a table with targets and baseline ratios."""

    def __init__(self, title: str, baseline: Path | None) -> None:
        self.title = title
        self.figures: dict[str, float] = {}
        self.targets: dict[str, float] = {}
        self.baseline = json.loads(baseline.read_text()) if baseline else None

    def add(self, name: str, value: float, target: float | None = None) -> None:
        self.figures[name] = value
        if target is not None:
            self.targets[name] = target

    def print(self, unit: str = "ms", scale: float = 1000.0) -> int:
        print(f"# {self.title}")
        header = f"{'figure':58s} {unit:>10s} {'target':>10s} {'ok':>4s}"
        if self.baseline:
            header += f" {'vs base':>9s}"
        print(header)
        failed = 0
        for name, value in self.figures.items():
            target = self.targets.get(name)
            ok = "" if target is None else ("yes" if value <= target else "NO")
            failed += ok == "NO"
            shown = "" if target is None else f"{target * scale:10.2f}"
            line = f"{name:58s} {value * scale:10.2f} {shown:>10s} {ok:>4s}"
            if self.baseline and name in self.baseline.get("figures", {}):
                base = self.baseline["figures"][name]
                line += f" {value / base:8.2f}x" if base else f" {'-':>9s}"
            print(line)
        return failed

    def finish(self, path: Path | None, unit: str = "ms") -> int:
        """The table after a blank line, saved to `path`; the exit code (1: a target missed)."""
        print()
        failed = self.print(unit=unit)
        self.save(path)
        return 1 if failed else 0

    def save(self, path: Path | None) -> None:
        if path:
            path.write_text(json.dumps({"title": self.title, "figures": self.figures,
                                        "targets": self.targets}, indent=1))
            print(f"saved to {path}", file=sys.stderr)
