"""Robot specs: the paper's robot loads as documented; bad specs fail with one clear line."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import PAPER_ROBOT, spec_dict, straight_tendon

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.robot import load_robot_spec, robot_spec_from_dict


def test_the_paper_robot_loads_with_its_documented_values(paper_spec):
    b = paper_spec.backbone
    assert (b.length, b.ds, b.outer_radius, b.inner_radius) == (0.2, 0.005, 0.003, 0.0)
    assert (b.youngs_modulus, b.poisson_ratio) == (9.1e7, 0.3)
    assert b.steps == 40
    assert paper_spec.disks.count == 9
    assert paper_spec.n_tendons == 4
    np.testing.assert_allclose(paper_spec.max_tensions, [9.73, 9.73, 9.73, 16.8125])
    np.testing.assert_allclose(paper_spec.displacement_limits, [[-0.01, 0.04]] * 4)
    assert paper_spec.tendons[3].angle == (3.6652, 47.124)
    # round trip through the YAML format keeps every value
    again = robot_spec_from_dict(paper_spec.to_dict(), "round trip")
    assert again.to_dict() == paper_spec.to_dict()


def test_routing_derivatives_match_finite_differences():
    tendon = robot_spec_from_dict(
        spec_dict(
            [
                {
                    "angle": [0.3, 20.0, -40.0],
                    "distance": [0.006, 0.01, 0.05],
                    "displacement_limits": [0, 0.01],
                    "max_tension": 5,
                }
            ]
        ),
    ).tendons[0]
    s = np.linspace(0.01, 0.19, 7)
    h = 1e-5
    rt = tendon.routing(s)
    d1 = (tendon.routing(s + h)[:, 0:3] - tendon.routing(s - h)[:, 0:3]) / (2 * h)
    d2 = (tendon.routing(s + h)[:, 3:6] - tendon.routing(s - h)[:, 3:6]) / (2 * h)
    np.testing.assert_allclose(rt[:, 3:6], d1, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rt[:, 6:9], d2, rtol=1e-5, atol=1e-6)
    angle = np.arctan2(rt[:, 1], rt[:, 0])
    np.testing.assert_allclose(np.unwrap(angle), 0.3 + 20 * s - 40 * s**2, atol=1e-12)


def _broken(edit) -> dict:
    data = spec_dict([straight_tendon()])
    edit(data)
    return data


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["backbone"].pop("length"), "backbone: 'length' is a required property"),
        (
            lambda d: d["backbone"].update(youngs_modulus="stiff"),
            "backbone.youngs_modulus: 'stiff' is not of type 'number'",
        ),
        (
            lambda d: d["backbone"].update(length=0.0),
            "backbone.length: 0.0 is less than or equal to the minimum of 0",
        ),
        (lambda d: d["backbone"].update(length=-0.2), "backbone.length: -0.2"),
        (lambda d: d["backbone"].update(inner_radius=0.004), "backbone.inner_radius: 0.004"),
        (lambda d: d["backbone"].update(ds=0.5), "backbone.ds: 0.5 is longer"),
        (
            lambda d: d["tendons"][0].update(max_tension="9"),
            "tendons[0].max_tension: '9' is not of type 'number'",
        ),
        (
            lambda d: d["tendons"][0].update(displacement_limits=[0.04, -0.01]),
            "tendons[0].displacement_limits: [0.04, -0.01] must be [min, max] with min < max",
        ),
        (
            lambda d: d["tendons"][0].update(displacement_limits=[0.01, 0.01]),
            "tendons[0].displacement_limits: [0.01, 0.01] must be [min, max] with min < max",
        ),
        (
            lambda d: d["tendons"][0].update(displacement_limits=[0.01]),
            "tendons[0].displacement_limits: [0.01] is too short",
        ),
        (lambda d: d["tendons"][0].update(distance=[0.02]), "tendons[0].distance: 0.02 m lies"),
        (lambda d: d["tendons"][0].update(distance=[0.005, -0.1]), "tendons[0].distance: negative"),
        (lambda d: d["disks"].update(count=2.5), "disks.count: 2.5 is not of type 'integer'"),
        (lambda d: d["backbone"].update(lenght=0.2), "backbone: Additional properties"),
        (lambda d: d.update(tendons=[]), "tendons: [] should be non-empty"),
        # numbers that are not finite, wherever they are (NaN passes every JSON Schema bound)
        (lambda d: d["backbone"].update(length=float("nan")), "backbone.length: nan is not a"),
        (
            lambda d: d["backbone"].update(youngs_modulus=float("inf")),
            "backbone.youngs_modulus: inf is not a finite number",
        ),
        (
            lambda d: d["tendons"][0].update(angle=[0.0, float("-inf")]),
            "tendons[0].angle[1]: -inf is not a finite number",
        ),
        (
            lambda d: d["tendons"][0].update(displacement_limits=[float("nan"), 0.04]),
            "tendons[0].displacement_limits[0]: nan is not a finite number",
        ),
        # a discretisation that would take minutes and gigabytes per solve
        (lambda d: d["backbone"].update(ds=1.0e-9), "backbone.ds: 1e-09 m gives 2e+08 integ"),
        (lambda d: d["backbone"].update(ds=0.2 / 2001), "more than 2000"),
        # physically impossible values
        (lambda d: d["backbone"].update(poisson_ratio=0.6), "backbone.poisson_ratio: 0.6"),
        (lambda d: d["backbone"].update(poisson_ratio=-1.0), "backbone.poisson_ratio: -1.0"),
        (
            lambda d: d["backbone"].update(youngs_modulus=1e13),
            "backbone.youngs_modulus: 10000000000000.0 is greater",
        ),
        (lambda d: d["disks"].update(density=1e5), "disks.density: 100000.0 is greater"),
        (
            lambda d: d["backbone"].update(inner_radius=0.003),
            "backbone.inner_radius: 0.003 must be below outer_radius (0.003)",
        ),
        (
            lambda d: d["disks"].update(radius=0.003),
            "disks.radius: 0.003 m must be larger than backbone.outer_radius (0.003 m)",
        ),
        (lambda d: d["disks"].update(count=100), "disks: 100 disks of thickness 0.003 m overlap"),
        (
            lambda d: d["tendons"][0].update(angle=[0.0, 1e200]),
            "tendons[0]: its routing or the routing's derivatives overflow",
        ),
    ],
)
def test_a_bad_spec_gives_one_line_naming_the_field(edit, message):
    with pytest.raises(TdcrError) as error:
        robot_spec_from_dict(_broken(edit), "robot.yaml")
    text = str(error.value)
    assert text.startswith("robot.yaml: ")
    assert message in text
    assert "\n" not in text


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(TdcrError, match=r"missing\.yaml: robot spec not found"):
        load_robot_spec(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("backbone: {length: 0.2\n")
    with pytest.raises(TdcrError, match=r"bad\.yaml: not valid YAML \(line"):
        load_robot_spec(bad)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(TdcrError, match=r"empty\.yaml: .*'backbone' is a required property"):
        load_robot_spec(empty)


def test_physical_edge_values_load():
    # an incompressible backbone (nu = 0.5), and the finest discretisation allowed
    spec = robot_spec_from_dict(_broken(lambda d: d["backbone"].update(poisson_ratio=0.5)))
    assert spec.backbone.shear_modulus == pytest.approx(spec.backbone.youngs_modulus / 3)
    fine = robot_spec_from_dict(_broken(lambda d: d["backbone"].update(ds=0.2 / 2000)))
    assert fine.backbone.steps == 2000


def test_a_spec_file_with_nan_names_the_file_and_field(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text(PAPER_ROBOT.read_text().replace("length: 0.2", "length: .nan"))
    assert ".nan" in path.read_text()
    with pytest.raises(TdcrError) as error:
        load_robot_spec(path)
    assert str(error.value) == f"{path}: backbone.length: nan is not a finite number"


def test_yaml_1_2_floats_and_optional_densities(tmp_path):
    data = spec_dict([straight_tendon()])
    text = yaml.safe_dump(data).replace("91000000.0", "9.1e7")
    assert "9.1e7" in text
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    spec = load_robot_spec(path)
    assert spec.backbone.youngs_modulus == 9.1e7
    assert spec.backbone.density == 1210.0  # default, used only for gravity


def test_command_line_values_nested_in_yaml_get_the_types_a_config_file_gives():
    from tdcr_mdn.schema import typed_command_line_values

    config = {
        "seed": 0,
        "train": {"hidden": 128, "epochs": 150, "learning_rate_schedule": "cosine"},
        "raw": {"source": "simulate"},
    }
    # what Snakemake's parser makes of --config seed=3 'train={...}' 'tags=[a, 2]'
    given = {
        "seed": 3,
        "train": {"hidden": ["64", "128"], "learning_rate": ["3e-3", "0.001"], "epochs": "20"},
        "tags": ["a", "2", "true", "null"],
    }
    config["seed"] = 3
    config["train"].update(given["train"])
    config["tags"] = given["tags"]
    typed_command_line_values(config, given)
    assert config["seed"] == 3
    assert config["train"] == {
        "hidden": [64, 128],
        "learning_rate": [0.003, 0.001],
        "epochs": 20,
        "learning_rate_schedule": "cosine",  # from the file, untouched
    }
    assert config["tags"] == ["a", 2, True, None]
    assert config["raw"] == {"source": "simulate"}
    # a top-level string is Snakemake's to type: left as it is
    config = {"raw": "1e-3"}
    typed_command_line_values(config, {"raw": "1e-3"})
    assert config == {"raw": "1e-3"}
