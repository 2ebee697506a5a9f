"""End to end through Snakemake on the small config, in a scratch working directory."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import REPO, free_port
from mlflow.tracking import MlflowClient
from test_tracking import LOAD_CHOSEN, fresh_python

from tdcr_mdn.capture.playback import read_depth_frames
from tdcr_mdn.mdn.trained import load_model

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
    assert jobs["train_model"] == 2 * 2 * 3 * 3  # hidden x learning_rate x K x seed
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
    for log in ("robot_model.log", "benchmark_cosserat.log", "simulate_shard/shard0.log"):
        assert (results / "logs" / log).stat().st_size > 0
    # the raw directory: (19 grid + 4 off-grid configurations) x 2 starts, 2 cameras x 2
    # shards, all checked
    raw = json.loads((results / "raw_summary.json").read_text())
    assert (raw["captures"], raw["configurations"], raw["shards"]) == (46, 23, [0, 1])
    assert raw["offgrid_configurations"] == 4
    assert raw["cameras"] == ["cam_a", "cam_b"]
    captures = pd.read_csv(results / "raw" / "captures.csv")
    sets = captures.groupby("config_id")["set"].first()
    assert (sets.loc[:18] == "grid").all() and (sets.loc[19:] == "offgrid").all()
    assert set(captures.loc[captures["set"] == "offgrid", "shard"]) == {0, 1}
    for name in raw["cameras"]:
        for shard in (0, 1):
            frames = list(read_depth_frames(results / "raw" / "bags" / f"{name}_shard{shard}.bag"))
            rows = captures[captures["shard"] == shard]
            assert len(frames) == 2 * len(rows)  # frames_per_capture: 2
            times = np.array([f.time_s for f in frames])
            inside = (times[:, None] >= rows["t_start"].to_numpy() - 1e-6) & (
                times[:, None] <= rows["t_end"].to_numpy() + 1e-6
            )
            assert np.all(inside.sum(axis=1) == 1)  # every frame in exactly one window
    assert (results / "sim" / "hysteresis.png").stat().st_size > 20_000
    # the collection's account from the simulator's truth: every capture, flags, the off-grid
    # set against its nearest training shapes (null without one), and its figure
    collected = json.loads((results / "sim" / "collection.json").read_text())
    assert collected["captures"] == 46 and collected["skipped"] == 0
    assert collected["configurations"] == {"grid": 19, "offgrid": 4}
    assert collected["split"] == {"train": 15, "test": 4, "offgrid": 4}
    assert set(collected["flagged"]) >= {"outside_crop_box", "below_base", "self_contact"}
    assert 0 < collected["capture_spread_backbone_rms_mm_median"] < 5
    assert collected["test_nearest_train_backbone_rms_mm_median"] > 0
    assert collected["offgrid_nearest_train_backbone_rms_mm_median"] > 0
    assert isinstance(collected["new_shapes"], bool)
    assert (results / "sim" / "offgrid_shapes.png").stat().st_size > 20_000
    assert (results / "logs" / "collection_summary.log").stat().st_size > 0
    # the dataset: every configuration, its split, every capture's points inside the box
    configurations = pd.read_parquet(results / "dataset" / "configurations.parquet")
    points = pd.read_parquet(results / "dataset" / "points.parquet")
    metadata = json.loads((results / "dataset" / "dataset.json").read_text())
    assert len(configurations) == 23 and (configurations["split"] == "test").sum() == 4
    offgrid = configurations.loc[configurations["split"] == "offgrid", "config_id"]
    assert sorted(offgrid) == [19, 20, 21, 22]
    split_counts = ((configurations["split"] == "train").sum(), 4)
    assert metadata["split"] == {
        "seed": 0,
        "test_fraction": 0.2,
        "train": 15,
        "test": 4,
        "offgrid": 4,
    }
    assert set(points["capture_id"]) == set(captures["capture_id"])
    box = metadata["bounding_box"]
    xyz = points[["x", "y", "z"]].to_numpy()
    assert np.all((xyz >= box["min"]) & (xyz <= box["max"]))
    assert metadata["provenance"]["frames"] == 4 * 46 and metadata["n_tendons"] == 4
    assert metadata["provenance"]["points"] == len(points)
    # the cameras: cameras.yaml carries the calibration error on cam_b (cam_a defines the robot
    # frame), the true poses are in the simulator's truth, and ingestion reports the
    # misregistration (registration is off by default: the poses used are cameras.yaml's)
    registration = json.loads((results / "ingest" / "registration.json").read_text())
    assert metadata["registration"]["cameras"] == registration["cameras"]
    assert not registration["enabled"] and registration["reference_camera"] == "cam_a"
    cameras_yaml = yaml.safe_load((results / "raw" / "cameras.yaml").read_text())["cameras"]
    for name, entry in registration["cameras"].items():
        assert entry["camera_to_robot"] == cameras_yaml[name]["camera_to_robot"]
    before = registration["cameras"]["cam_b"]["misregistration"]["before"]
    assert before["translation_mm"] == pytest.approx(2.0)
    assert before["rotation_deg"] == pytest.approx(0.2)
    cam_a = registration["cameras"]["cam_a"]["misregistration"]["before"]
    assert cam_a == pytest.approx({"translation_mm": 0.0, "rotation_deg": 0.0}, abs=1e-9)
    truth_cameras = json.loads((results / "sim" / "truth" / "cameras.json").read_text())
    assert truth_cameras["cameras"]["cam_b"]["error"]["translation_mm"] == pytest.approx(2.0)
    for figure in (
        "fig3_point_clouds.png",
        "dataset_spread.png",
        "fig4_nll_vs_components.png",
        "fig5_gmm_samples.png",
    ):
        assert (results / "figures" / figure).stat().st_size > 20_000
    # the sweep: K = 1..3 x seeds 0, 1 trained (two jobs at a time on one SQLite store), K
    # chosen on validation by the parsimony rule, every NLL also in Eq. 7's convention
    selection = json.loads((results / "models" / "selection.json").read_text())
    assert {(m["components"], m["seed"]) for m in selection["per_model"]} == {
        (k, s) for k in (1, 2, 3) for s in (0, 1)
    }
    assert selection["selected_by"] == "validation" and "validation NLL" in selection["rule"]
    assert selection["components"] in {1, 2, 3} and selection["seed"] in {0, 1}
    assert selection["test_loss_eq7"] == pytest.approx(selection["test_nll"] - 2.7568, abs=1e-4)
    per_k = {row["components"]: row for row in selection["per_k"]}
    assert set(per_k) == {1, 2, 3} and all(row["seeds"] == [0, 1] for row in per_k.values())
    for row in per_k.values():
        assert {"val_nll_mean", "val_nll_std", "test_nll_mean", "test_nll_std"} <= set(row)
        assert row["test_loss_eq7_mean"] == pytest.approx(row["test_nll_mean"] - 2.7568, abs=1e-4)
        assert isinstance(row["collapsed_seeds"], list)
    chosen_row = per_k[selection["components"]]
    assert chosen_row["val_nll_mean"] <= selection["best_val_nll_mean"] + selection["tolerance"]
    assert not any(
        row["val_nll_mean"] <= selection["best_val_nll_mean"] + selection["tolerance"]
        and row["eligible"]
        for k, row in per_k.items()
        if k < selection["components"]
    )
    assert selection["model_folder"].endswith(f"K{selection['components']}/seed{selection['seed']}")
    assert (results / "models" / "chosen" / "model.pt").read_bytes() == (
        tmp_path / selection["model_folder"] / "model.pt"
    ).read_bytes()
    client = MlflowClient(tracking_uri=f"sqlite:///{results / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("tdcr-mdn-reproduction")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if r.info.run_name == "reproduction"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId")]
    assert len(parents) == 1 and len(children) == 6
    assert {c.info.run_name for c in children} == {
        f"K{k}-seed{s}" for k in (1, 2, 3) for s in (0, 1)
    }
    assert all(c.data.tags["mlflow.parentRunId"] == parents[0].info.run_id for c in children)
    assert all(c.info.status == "FINISHED" and "test_nll" in c.data.metrics for c in children)
    history = client.get_metric_history(children[0].info.run_id, "val_nll")
    assert len(history) >= 2 and sorted(h.step for h in history) == list(range(len(history)))
    assert {a.path for a in client.list_artifacts(parents[0].info.run_id)} >= {"figures"}
    assert [a.path for a in client.list_artifacts(children[0].info.run_id, "model")]
    # timing: every model of the sweep against the Cosserat rod model, logged to the parent
    timing = json.loads((results / "timing" / "timing.json").read_text())
    assert timing["settings"]["configurations"] == 300 and timing["threads"]["batched"] == 2
    assert [e["components"] for e in timing["sweep"]] == [1, 2, 3]
    assert timing["chosen"] == f"default/K{selection['components']}"
    table = pd.read_csv(results / "timing" / "timing.csv")
    assert {"Cosserat rod, tension", "Cosserat rod, displacement warm"} <= set(table["method"])
    assert (results / "figures" / "timing.png").stat().st_size > 20_000
    parent = client.get_run(parents[0].info.run_id)
    assert "timing.ratio_cosserat_tension_over_mdn_single" in parent.data.metrics
    assert {a.path for a in client.list_artifacts(parents[0].info.run_id, "timing")} >= {
        "timing/timing.png",
        "timing/timing.json",
    }
    # inverse kinematics over the test and off-grid sets, against the baselines, in MLflow
    cases = pd.read_csv(results / "ik" / "cases.csv")
    for split in ("test", "offgrid"):
        assert sorted(cases.loc[cases["split"] == split, "config_id"]) == sorted(
            configurations.loc[configurations["split"] == split, "config_id"]
        )
    assert {"true_nll", "ik_nll", "ik_on_boundary", "ik_boundary"} <= set(cases)
    ik = json.loads((results / "ik" / "summary.json").read_text())
    assert set(ik["methods"]) == {"ik", "nearest", "tip_ik", "true"}
    assert set(ik["splits"]) == {"test", "offgrid"}
    assert ik["splits"]["test"]["methods"] == ik["methods"]
    for entry in ik["splits"].values():
        assert set(entry["methods"]) == {"ik", "nearest", "tip_ik", "true"}
        assert "median_loss_eq7" in entry["methods"]["ik"]
    assert ik["methods"]["ik"]["median_nll"] <= ik["methods"]["nearest"]["median_nll"]
    # the compiled path timed beside torch's reference on the same test cases, same answers
    assert ik["timing"]["compiled_network"] is True and ik["timing"]["cases"] >= 1
    assert ik["timing"]["compiled"]["median_ms"] > 0 and ik["timing"]["reference"]["median_ms"] > 0
    assert ik["timing"]["max_nll_difference"] < 1e-6
    for figure in ("fig8_ik_nll.png", "fig9_ik_geometry.png"):
        assert (results / "figures" / figure).stat().st_size > 20_000
    parent = client.get_run(parents[0].info.run_id)
    assert "ik.ik.median_tip_error_mm" in parent.data.metrics
    assert "ik.offgrid.ik.median_tip_error_mm" in parent.data.metrics
    # planning: the nominal and optimised trajectories, the bound checked by Monte Carlo
    planning = json.loads((results / "planning" / "planning.json").read_text())
    for name in ("nominal", "optimised"):
        assert planning[name]["bound_holds"]
        assert len(planning["trajectories"][name]["states"]) == 8
    assert planning["optimised"]["bound"] <= planning["nominal"]["bound"]
    # ... and the stochastic robot's own collision rate along both, inside the support
    for name in ("nominal", "optimised"):
        robot = planning["robot_collision"][name]
        assert {"trials", "rate", "low", "high", "per_state"} <= set(robot)
        assert robot["trials"] == 20 and robot["low"] <= robot["rate"] <= robot["high"]
        assert len(robot["per_state"]) == 8
        states = np.array(planning["trajectories"][name]["states"])
        assert np.clip(states, 0, None).sum(axis=1).max() <= 0.05 + 1e-12
    assert len(pd.read_csv(results / "planning" / "optimisation.csv")) == 5
    for figure in ("fig6_environment.png", "fig7_collision_bound.png"):
        assert (results / "figures" / figure).stat().st_size > 20_000
    assert "planning.nominal_bound" in client.get_run(parents[0].info.run_id).data.metrics
    # the report: every figure embedded, the claims table, logged with the run
    page = (results / "report.html").read_text()
    assert page.count("<img ") == 14 and page.count("data:image/png;base64,") == 14
    assert "id='offgrid_shapes'" in page and "id='calibration'" in page
    # the mixtures' calibration on both held-out splits (beyond the paper)
    calibration = json.loads((results / "evaluation" / "calibration.json").read_text())
    assert set(calibration) == {"test", "offgrid"}
    for entry in calibration.values():
        assert len(entry["observed"]) == 9 and 0.0 <= entry["calibration_error"] <= 1.0
    assert "Calibration: mean" in page
    assert "The paper's claims" in page and "2,277 / 253" in page
    assert f"{split_counts[0]:,} / {split_counts[1]:,}" in page
    artifacts = {a.path for a in client.list_artifacts(parents[0].info.run_id)}
    assert "report.html" in artifacts
    figures = {a.path for a in client.list_artifacts(parents[0].info.run_id, "figures")}
    assert "figures/fig3_point_clouds.png" in figures and "figures/fig9_ik_geometry.png" in figures
    # MLflow as its users expect: a model-development experiment, the parent FINISHED by the
    # report, source and config on the runs, every model an MLflow model, the chosen registered
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    parent = client.get_run(parents[0].info.run_id)
    assert parent.info.status == "FINISHED" and "config.yaml" in artifacts
    assert parent.data.params["train.hidden"] and parent.data.params["seed"] == "0"
    commit = parent.data.tags.get("mlflow.source.git.commit")
    assert commit is None or len(commit) == 40
    assert all(c.data.tags.get("mlflow.source.git.commit") == commit for c in children)
    logged = client.search_logged_models(experiment_ids=[experiment.experiment_id])
    assert sorted(m.source_run_id for m in logged) == sorted(c.info.run_id for c in children)
    registered = selection["registered_model"]
    assert registered["uri"] == "models:/tdcr-mdn@chosen"
    version = client.get_model_version_by_alias("tdcr-mdn", "chosen")
    chosen_metrics = json.loads((tmp_path / selection["model_folder"] / "metrics.json").read_text())
    assert version.run_id == chosen_metrics["mlflow_run_id"]
    assert version.source == f"models:/{chosen_metrics['mlflow_model_id']}"
    assert registered["model_id"] == chosen_metrics["mlflow_model_id"]
    test_table = configurations.loc[configurations["split"] == "test", ["d1", "d2", "d3", "d4"]]
    done = fresh_python(
        LOAD_CHOSEN,
        json.dumps(test_table.to_dict("list")),
        env={"MLFLOW_TRACKING_URI": f"sqlite:///{results / 'mlflow.db'}"},
    )
    assert done.returncode == 0, done.stderr[-3000:]
    predicted = json.loads(done.stdout.strip().splitlines()[-1])
    expected = load_model(results / "models" / "chosen").mixtures(test_table.to_numpy())
    for name in ("weights", "means", "covariances"):
        reference = [g.to_json()[name] for g in expected]
        np.testing.assert_allclose(np.array(predicted[name]), reference, rtol=1e-6)
    # Snakemake's own report: every figure and table flagged with report(), with its caption
    built = snakemake(tmp_path, "--report", "results/snakemake-report.zip", "--configfile", SMALL)
    assert built.returncode == 0, built.stderr[-3000:]
    with zipfile.ZipFile(results / "snakemake-report.zip") as archive:
        names = {Path(name).name for name in archive.namelist()}
    shown = {
        "robot_model.png",
        "hysteresis.png",
        "offgrid_shapes.png",
        "fig3_point_clouds.png",
        "dataset_spread.png",
        "fig4_nll_vs_components.png",
        "sweep_test_nll.png",
        "fig5_gmm_samples.png",
        "timing.png",
        "fig6_environment.png",
        "fig7_collision_bound.png",
        "fig8_ik_nll.png",
        "fig9_ik_geometry.png",
        "calibration.png",
        "timing.csv",
        "cases.csv",
        "optimisation.csv",
        "report.html",
    }
    assert shown <= names, shown - names
    # a second run has nothing to do
    again = snakemake(tmp_path, "all", "benchmarks", "-n", "--configfile", SMALL)
    assert "Nothing to be done" in again.stdout + again.stderr
    # a lost output is remade with what depends on it, nothing else
    (results / "planning" / "planning.json").unlink()
    redo = snakemake(tmp_path, "all", "-n", "--configfile", SMALL)
    planned = {
        line.split()[1].rstrip(":")
        for line in redo.stdout.splitlines()
        if line.split()[:1] in (["rule"], ["localrule"])
    }
    assert planned == {"planning", "report", "all"}, planned
    # pointed at a recorded raw directory, the pipeline skips the simulation
    recorded = tmp_path / "recorded"
    shutil.copytree(results / "raw", recorded)
    real = tmp_path / "real.yaml"
    config = yaml.safe_load(Path(SMALL).read_text())
    config["raw"] = {"source": str(recorded)}
    real.write_text(yaml.safe_dump(config))
    elsewhere = tmp_path / "elsewhere"
    plan = snakemake(elsewhere, "raw", "-n", "--configfile", str(real))
    assert plan.returncode == 0, plan.stderr
    assert "validate_raw" in plan.stdout and "simulate_shard" not in plan.stdout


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
