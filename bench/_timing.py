"""Timing helper shared by the benchmarks (run as scripts: bench/ is on sys.path)."""

from __future__ import annotations

import statistics
import time


def median_time(fn, *, repeat: int, inner: int) -> float:
    """Median over `repeat` batches of the mean time of `inner` calls, seconds."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return statistics.median(samples)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (a one-line usage error, exit 2, otherwise)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


def int_list(text: str) -> list[int]:
    """argparse type: comma-separated integers >= 1, e.g. ``1000,10000``."""
    return [positive_int(part) for part in text.split(",")]


def choice_list(*choices: str):
    """argparse type: a comma-separated subset of ``choices``."""
    import argparse

    def parse(text: str) -> list[str]:
        parts = [p.strip() for p in text.split(",")]
        bad = [p for p in parts if p not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"{bad[0]!r}: expected a comma list of {', '.join(choices)}")
        return parts

    return parse


def kv_table(title: str, d: dict) -> str:
    """A two-column markdown table of ``d`` (nested dicts as dotted keys, floats to 4 digits)."""
    rows: list[tuple[str, str]] = []

    def add(prefix: str, v) -> None:
        if isinstance(v, dict):
            for k, w in v.items():
                add(f"{prefix}.{k}" if prefix else str(k), w)
        else:
            rows.append((prefix, f"{v:.4g}" if isinstance(v, float) else str(v)))

    add("", d)
    return "\n".join([f"**{title}**", "", "| quantity | value |", "| --- | --- |", *(f"| {k} | {v} |" for k, v in rows)])
