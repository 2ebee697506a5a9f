# Shared by every stage: config validation at start-up, paths, and the robot spec.

from pathlib import Path

from snakemake.exceptions import WorkflowError
from snakemake.utils import min_version

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.robot import load_robot_spec
from tdcr_mdn.schema import load_schema, validate

min_version("9.0")

REPO = Path(workflow.basedir)


def repo_path(path):
    """A config path: as given when it exists (relative to the working directory), else
    relative to the repository, so that runs with --directory elsewhere find config/."""
    candidate = Path(path)
    if candidate.is_absolute() or candidate.exists():
        return str(candidate)
    return str(REPO / candidate)


def _validated_config():
    sources = ", ".join(str(f) for f in workflow.configfiles) or "config"
    schema = load_schema(Path(workflow.current_basedir) / "../schemas/config.schema.yaml")
    try:
        checked = validate(config, schema, f"config ({sources})")
        load_robot_spec(repo_path(checked["robot"]))  # fail now, not in the first job
    except TdcrError as error:
        raise WorkflowError(str(error)) from None
    return checked


config.update(_validated_config())
ROBOT_SPEC = repo_path(config["robot"])
ENV = "../envs/tdcr-mdn.yaml"  # conda env of every rule (relative to workflow/rules/)
