"""A checkout whose path holds a space: Snakemake runs a ``script:`` job as ``{python} {script}``
with only the script quoted, so with the virtual environment inside such a checkout every job
failed in bash (exit 127). The workflow makes Snakemake quote the Python too
(:func:`tdcr_mdn.workflow.quoting.quote_script_python`). Here a one-rule workflow runs from a
folder with spaces, with a virtual environment there (links to this one's interpreter and
packages), without and with the fix."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

MINI = """
from tdcr_mdn.workflow.quoting import quote_script_python

if config.get("quote", "yes") == "yes":
    quote_script_python()

rule all:
    output: "out dir/done.txt"
    log: "logs/the job.log"
    script: "the job.py"
"""

JOB = """
from tdcr_mdn.workflow import job_log

with job_log(snakemake):
    open(snakemake.output[0], "w").write("ran")
"""


@pytest.fixture
def spaced(tmp_path) -> Path:
    """A folder 'a checkout; with spaces' holding the workflow and a virtual environment whose
    python is this one's interpreter and whose lib/ is this environment's."""
    folder = tmp_path / "a checkout; with spaces"
    venv = folder / ".venv"
    (venv / "bin").mkdir(parents=True)
    here = Path(sys.prefix)
    (venv / "pyvenv.cfg").write_text((here / "pyvenv.cfg").read_text())
    (venv / "bin" / "python").symlink_to(os.path.realpath(sys.executable))
    (venv / "lib").symlink_to(here / "lib")
    (folder / "Snakefile").write_text(MINI)
    (folder / "the job.py").write_text(JOB)
    return folder


def _run(folder: Path, *config: str) -> subprocess.CompletedProcess:
    python = folder / ".venv" / "bin" / "python"
    command = [str(python), "-m", "snakemake", "-s", str(folder / "Snakefile"), "-d", str(folder)]
    return subprocess.run(
        [*command, "--cores", "1", *(["--config", *config] if config else [])],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_script_jobs_run_from_a_path_with_spaces(spaced):
    result = _run(spaced)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (spaced / "out dir" / "done.txt").read_text() == "ran"


def test_without_the_fix_snakemake_splits_the_path(spaced):
    """The failure the fix removes, so that the test above can fail."""
    result = _run(spaced, "quote=no")
    assert result.returncode != 0
    assert "No such file or directory" in result.stderr
    assert not (spaced / "out dir" / "done.txt").exists()
