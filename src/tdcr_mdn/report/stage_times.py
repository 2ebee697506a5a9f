"""The report's time per stage, from what ran: every rule that left a benchmark file under
results/benchmarks/rules/ (``<rule>.tsv``, or ``<rule>/*.tsv`` for a rule with wildcards), under
the stage whose rule file defines it (workflow/rules/<stage>.smk, in the Snakefile's order)."""

from __future__ import annotations

import csv
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

_INCLUDE = re.compile(r"^include:\s*[\"']([^\"']+)[\"']", re.MULTILINE)
_RULE = re.compile(r"^(?:rule|checkpoint)\s+(\w+)\s*:", re.MULTILINE)


def rule_stages(snakefile: Path) -> dict[str, str]:
    """Each rule's stage: rule name -> the name of the rule file that defines it (its stem),
    the rule files in the order the Snakefile includes them."""
    stages: dict[str, str] = {}
    for include in _INCLUDE.findall(snakefile.read_text()):
        rule_file = snakefile.parent / include
        for rule in _RULE.findall(rule_file.read_text()):
            stages[rule] = rule_file.stem
    return stages


def rules_that_ran(benchmarks: Path) -> list[str]:
    """The rules with a benchmark file under ``benchmarks``, by name."""
    if not benchmarks.is_dir():
        return []
    ran = {p.stem for p in benchmarks.glob("*.tsv")}
    ran |= {d.name for d in benchmarks.iterdir() if d.is_dir() and any(d.glob("*.tsv"))}
    return sorted(ran)


def _in_order(order: list[str]) -> Callable[[str], tuple[bool, int, str]]:
    """A sort key: the names in ``order`` first, as there, then the others by name."""
    position = {name: k for k, name in enumerate(order)}
    return lambda name: (name not in position, position.get(name, 0), name)


def _job_records(benchmarks: Path, rule: str) -> list[dict[str, str]]:
    records = []
    for path in [benchmarks / f"{rule}.tsv", *sorted((benchmarks / rule).glob("*.tsv"))]:
        if path.is_file():
            with open(path) as handle:
                records += list(csv.DictReader(handle, delimiter="\t"))
    return records


def stage_times(benchmarks: Path, stages: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Per stage that ran: its rules that ran, jobs, summed and longest job wall time (s), peak
    memory (MB), from Snakemake's benchmark files. ``stages`` (rule -> stage,
    :func:`rule_stages`) orders and groups them; a rule it does not name is a stage of its own,
    after the others."""
    stages = stages or {}
    grouped: dict[str, list[str]] = {}
    for rule in sorted(rules_that_ran(benchmarks), key=_in_order(list(stages))):
        grouped.setdefault(stages.get(rule, rule), []).append(rule)
    rows = []
    for stage in sorted(grouped, key=_in_order(list(dict.fromkeys(stages.values())))):
        rules = grouped[stage]
        seconds, longest, peak, jobs = 0.0, 0.0, 0.0, 0
        for rule in rules:
            for record in _job_records(benchmarks, rule):
                s = float(record["s"])
                rss = record.get("max_rss", "NA")
                seconds += s
                longest = max(longest, s)
                peak = max(peak, float(rss) if rss not in ("NA", "-", "") else 0.0)
                jobs += 1
        if jobs:
            rows.append(
                {
                    "stage": stage,
                    "rules": rules,
                    "jobs": jobs,
                    "job_seconds": seconds,
                    "longest_job_seconds": longest,
                    "peak_rss_mb": peak,
                }
            )
    return rows
