"""User-facing errors: one clear line that names the file, field or value at fault.

Every error a user can cause by bad input (a spec, a config, a command-line value) is raised as
:class:`TdcrError`; the CLI and the Snakemake scripts print its message without a traceback.
"""

from __future__ import annotations


class TdcrError(ValueError):
    """Bad input from the user; ``str(error)`` is a single line meant to be printed as is."""
