"""The workflow as Snakemake sees it: dry runs of the DAG, lint and formatting, and configs or a
tracking server that stop a run before its first job (tests/test_small_config.py runs the small
config end to end)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO, free_port

SNAKEMAKE = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile")]
SMALL = str(REPO / "config" / "small.yaml")


def snakemake(workdir: Path, *args: str, timeout_s: float = 600) -> subprocess.CompletedProcess:
    """Snakemake on the repository's workflow in ``workdir``; the timeout only stops a hang,
    and fails naming the jobs that had not finished, with the ends of their logs."""
    try:
        return subprocess.run(
            [*SNAKEMAKE, "-d", str(workdir), *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as error:
        stderr = error.stderr or b""
        stderr = stderr.decode(errors="replace") if isinstance(stderr, bytes) else stderr
        pytest.fail(f"snakemake ran past {timeout_s:.0f} s\n{unfinished_jobs(stderr, workdir)}")


def unfinished_jobs(stderr: str, workdir: Path, lines: int = 15) -> str:
    """The jobs that Snakemake's output ``stderr`` shows started and not finished, each with the
    last ``lines`` lines of its log (relative to ``workdir``)."""
    started: dict[str, tuple[str, str | None]] = {}  # jobid: (rule, log)
    rule, log = None, None
    finished = set()
    for line in stderr.splitlines():
        text = line.strip()
        if text.startswith(("rule ", "localrule ")) and text.endswith(":"):
            rule, log = text.split()[1].rstrip(":"), None
        elif text.startswith("log: ") and rule:
            log = text.removeprefix("log: ").split(",")[0].strip()
        elif text.startswith("jobid: ") and rule:
            started[text.split()[1]] = (rule, log)
            rule = None
        elif text.startswith("Finished jobid: "):
            finished.add(text.split()[2])
    parts = []
    for jobid, (name, log_path) in started.items():
        if jobid in finished:
            continue
        tail = "(no log)"
        if log_path and (workdir / log_path).is_file():
            tail = "\n".join((workdir / log_path).read_text(errors="replace").splitlines()[-lines:])
        parts.append(f"--- job {jobid}, rule {name}, unfinished; {log_path}:\n{tail}")
    return "\n".join(parts) or "no job was running:\n" + "\n".join(stderr.splitlines()[-lines:])


def test_dry_run_on_the_paper_config(tmp_path):
    result = snakemake(tmp_path, "-n")
    assert result.returncode == 0, result.stderr
    assert "robot_model" in result.stdout


def test_list_valued_settings_sweep_every_combination(tmp_path):
    sweep = str(REPO / "config" / "sweep-example.yaml")
    result = snakemake(
        tmp_path, "models", "-n", "--configfile", str(REPO / "config" / "config.yaml"), sweep
    )
    assert result.returncode == 0, result.stderr
    jobs = {
        line.split()[0]: int(line.split()[1])
        for line in result.stdout.splitlines()
        if len(line.split()) == 2 and line.split()[1].isdigit()
    }
    # a job per (combination, K), each training its 3 seeds as one pack
    assert jobs["train_models"] == 2 * 2 * 3  # hidden x learning_rate x K
    assert "results/models/hidden-64_learning_rate-0.003/K7/seed2/model.pt" in result.stdout


def test_a_sweep_given_on_the_command_line_is_typed_like_a_config_file(tmp_path):
    # Snakemake hands '--config train={...}' over with every nested value a string
    result = snakemake(
        tmp_path, "models", "-n", "--config", "train={hidden: [64, 128], learning_rate: [3e-3]}"
    )
    assert result.returncode == 0, result.stderr
    # 3e-3 read as the number 0.003 (YAML 1.2), as in a config file
    assert "results/models/hidden-64_learning_rate-0.003/K10/seed0/model.pt" in result.stdout
    assert "results/models/hidden-128_learning_rate-0.003/K1/seed1/model.pt" in result.stdout


def test_lint_is_clean():
    result = subprocess.run(
        [*SNAKEMAKE, "--lint"], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_snakefmt_is_clean():
    snakefmt = str(Path(sys.executable).with_name("snakefmt"))
    files = ["Snakefile", *sorted(str(p) for p in (REPO / "workflow" / "rules").glob("*.smk"))]
    result = subprocess.run(
        [snakefmt, "--check", *files], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"grid": {"levels": 1, "max_total_pull": 0.001}}, "no configuration has a total pull"),
        (
            {"offgrid": {"configurations": 4, "min_grid_distance": 3.0}},
            "simulation.offgrid: 0 of 4 configurations found in 1,003,520 draws",
        ),
        (
            {
                "cameras": [
                    {"name": "c", "serial": "1", "position": [0.35, 0, 0.1], "look_at": [1, 0, 0.1]}
                ]
            },
            "camera c: sees 0% of the straight robot",
        ),
        (
            {
                "cameras": [
                    {
                        "name": "c",
                        "serial": "1",
                        "transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]],
                    }
                ]
            },
            "the last row must be [0, 0, 0, 1]",
        ),
    ],
)
def test_a_bad_simulation_config_stops_before_any_work(tmp_path, edit, message):
    config = yaml.safe_load(Path(SMALL).read_text())
    config["simulation"].update(edit)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(config))
    result = snakemake(tmp_path, "--cores", "1", "--configfile", str(bad))
    assert result.returncode != 0
    assert message in result.stderr
    assert not (tmp_path / "results").exists()


def test_a_tracking_server_that_is_down_stops_the_run_before_any_job(tmp_path):
    closed = f"http://127.0.0.1:{free_port()}"
    result = subprocess.run(
        [*SNAKEMAKE, "-d", str(tmp_path), "--cores", "1", "--configfile", SMALL],
        capture_output=True,
        text=True,
        timeout=600,
        env=os.environ | {"MLFLOW_TRACKING_URI": closed},
    )
    assert result.returncode != 0
    assert f"MLflow: the tracking server at {closed} cannot be reached (Connection refused)" in (
        result.stderr
    )
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "results").exists()


def test_a_bad_config_stops_before_any_job_with_one_clear_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        Path(SMALL).read_text().replace("workspace_samples: 100", "workspace_samples: 0")
    )
    result = snakemake(tmp_path, "--cores", "1", "--configfile", str(bad))
    assert result.returncode != 0
    assert "robot_model.workspace_samples: 0 is less than the minimum of 1" in result.stderr
    assert not (tmp_path / "results").exists()
