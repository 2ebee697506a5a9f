"""What users type at the workflow: numbers in config files as they write them (``3e-3``, read
as strings by Snakemake's YAML 1.1)."""

from __future__ import annotations

import yaml
from conftest import REPO
from test_workflow import snakemake

from tdcr_mdn.schema import typed_config_file_values

USER_CONFIG = """\
train:
  learning_rate: [1e-3, 3e-3]   # YAML 1.1 (Snakemake's): two strings
  epochs: 2
  hidden: 64
simulation:
  cameras:
    - {name: cam_a, serial: "130322270001", position: [0.35, 0.0, 1e-1], look_at: [0, 0, 0.1]}
  label: '5e-3'                 # quoted: a string in every YAML
"""


def test_config_numbers_as_users_write_them_are_numbers(tmp_path):
    path = tmp_path / "user.yaml"
    path.write_text(USER_CONFIG)
    config = yaml.safe_load(USER_CONFIG)  # as Snakemake reads --configfile
    assert config["train"]["learning_rate"] == ["1e-3", "3e-3"]
    typed_config_file_values(config, [path])
    assert config["train"]["learning_rate"] == [0.001, 0.003]
    assert config["simulation"]["cameras"][0]["position"] == [0.35, 0.0, 0.1]
    assert config["simulation"]["cameras"][0]["serial"] == "130322270001"
    assert config["simulation"]["label"] == "5e-3"
    assert config["train"]["epochs"] == 2


def test_the_workflow_takes_3e_3_from_a_config_file(tmp_path):
    path = tmp_path / "user.yaml"
    path.write_text("train:\n  learning_rate: [1e-3, 3e-3]\n")
    result = snakemake(
        tmp_path, "models", "-n", "--configfile", str(REPO / "config" / "config.yaml"), str(path)
    )
    assert result.returncode == 0, result.stderr[-3000:]
    for rate in ("0.001", "0.003"):
        assert f"learning_rate-{rate}/" in result.stdout
