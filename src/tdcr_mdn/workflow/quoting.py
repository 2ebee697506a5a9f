"""Paths with spaces where Snakemake runs a command: Snakemake 9 runs a ``script:`` as
``{py_exec} {fname:q}``, the script quoted but not the Python that runs it, so a checkout whose
path holds a space (the virtual environment inside it) fails every script job in bash, exit
127 ("No such file or directory" for the path's first word). :func:`quote_script_python`
makes Snakemake quote it too."""

from __future__ import annotations

import functools
from typing import Any

_UNQUOTED = "{py_exec} {fname:q}"  # snakemake.script.PythonScript.execute_script's command


def quote_script_python() -> None:
    """Make Snakemake quote the Python of ``script:`` jobs (as it quotes the script), for this
    process; calling it again changes nothing."""
    from snakemake.script import PythonScript

    original = PythonScript.execute_script
    if getattr(original, "_tdcr_quoted", False):
        return

    @functools.wraps(original)
    def execute_script(self: Any, fname: str, edit: bool = False) -> None:
        execute_cmd = self._execute_cmd

        def quoted(cmd: str, **kwargs: Any) -> Any:
            return execute_cmd("{py_exec:q} {fname:q}" if cmd == _UNQUOTED else cmd, **kwargs)

        self._execute_cmd = quoted
        try:
            original(self, fname, edit)
        finally:
            del self._execute_cmd

    execute_script._tdcr_quoted = True  # type: ignore[attr-defined]
    PythonScript.execute_script = execute_script
