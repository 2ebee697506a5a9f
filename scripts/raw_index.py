"""Rule raw_index: captures.csv and cameras.yaml of the simulated raw directory (captures.csv
keeps the plan's column set: "grid" or "offgrid" per capture; cameras.yaml the poses a
calibration with simulation.camera_calibration_error gives, the true ones going to the
simulator's truth)."""

import os

import pandas as pd

from tdcr_mdn.capture.raw import CameraRecord, write_cameras_yaml, write_captures_csv
from tdcr_mdn.capture.simulate import SimulationSettings, calibrated_placements
from tdcr_mdn.capture.truth import write_camera_truth
from tdcr_mdn.errors import TdcrError
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    rod = CosseratRod(load_robot_spec(job.input.robot))
    settings = SimulationSettings.from_config(job.params.settings, rod)
    captures = pd.concat([pd.read_csv(path) for path in job.input.captures])
    captures = captures.sort_values("capture_id").reset_index(drop=True)
    if "set" not in captures.columns:
        raise TdcrError(f"{job.input.captures[0]}: no column set (a plan from before it?)")
    write_captures_csv(job.output.captures, captures)
    raw_dir = os.path.dirname(job.output.cameras)
    error = settings.calibration_error
    calibrated = calibrated_placements(settings.placements, error, job.params.seed)
    records = [
        CameraRecord(
            name=placement.name,
            serial=placement.serial,
            bags={
                shard: os.path.relpath(
                    os.path.join("results/raw/bags", f"{placement.name}_shard{shard}.bag"), raw_dir
                )
                for shard in job.params.shards
            },
            camera_to_robot=placement.camera_to_robot,
        )
        for placement in calibrated
    ]
    write_cameras_yaml(job.output.cameras, records)
    write_camera_truth(
        job.output.camera_truth,
        {p.name: p.camera_to_robot for p in settings.placements},
        {p.name: p.camera_to_robot for p in calibrated},
        {"translation": error.translation, "rotation_deg": error.rotation_deg},
    )
    job.log.info(
        "%d captures, %d cameras x %d shards",
        len(captures),
        len(records),
        len(job.params.shards),
    )
