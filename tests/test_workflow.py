"""End to end through Snakemake on the small config, in a scratch working directory."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

SNAKEMAKE = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile")]
SMALL = str(REPO / "config" / "small.yaml")


def snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*SNAKEMAKE, "-d", str(workdir), *args], capture_output=True, text=True, timeout=600
    )


def test_dry_run_on_the_paper_config(tmp_path):
    result = snakemake(tmp_path, "-n")
    assert result.returncode == 0, result.stderr
    assert "robot_model" in result.stdout


def test_lint_is_clean():
    result = subprocess.run(
        [*SNAKEMAKE, "--lint"], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.slow
def test_small_config_end_to_end(tmp_path):
    result = snakemake(tmp_path, "all", "benchmarks", "--cores", "2", "--configfile", SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    results = tmp_path / "results"
    summary = json.loads((results / "robot" / "robot_model.json").read_text())
    assert len(summary["workspace_tips"]) == 100
    assert len(summary["pulls"]) == 4 * 2
    png = (results / "robot" / "robot_model.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    report = json.loads((results / "benchmarks" / "cosserat.json").read_text())
    assert report["per_call"]["tension"]["count"] == 300
    assert set(report["meets_targets"]) == {"tension", "displacement_warm", "displacement_cold"}
    for log in ("robot_model.log", "benchmark_cosserat.log"):
        assert (results / "logs" / log).stat().st_size > 0
    # a second run has nothing to do
    again = snakemake(tmp_path, "all", "benchmarks", "-n", "--configfile", SMALL)
    assert "Nothing to be done" in again.stdout + again.stderr


def test_a_bad_config_stops_before_any_job_with_one_clear_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        Path(SMALL).read_text().replace("workspace_samples: 100", "workspace_samples: 0")
    )
    result = snakemake(tmp_path, "--cores", "1", "--configfile", str(bad))
    assert result.returncode != 0
    assert "robot_model.workspace_samples: 0 is less than the minimum of 1" in result.stderr
    assert not (tmp_path / "results").exists()
