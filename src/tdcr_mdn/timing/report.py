"""A timing report's table, text and MLflow metrics (the report:
:func:`tdcr_mdn.timing.stage.time_kinematics`)."""

from __future__ import annotations

from typing import Any


def timing_table(report: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of the timing table: one per method, per-call milliseconds (batched rows give
    the time per configuration)."""
    rows = [
        {"method": f"MDN {report['chosen']} (compiled, 1 call)", "kind": "mdn_single"}
        | report["mdn"]["single"],
        {"method": f"MDN {report['chosen']} (torch, 1 call)", "kind": "mdn_torch_single"}
        | report["mdn"]["single_torch"],
    ]
    if "floor" in report["mdn"]:  # reports written before the floor was measured lack it
        floor = {k: v for k, v in report["mdn"]["floor"].items() if k.endswith("_ms")}
        rows.append(
            {"method": f"MDN {report['chosen']} floor (call + read weights)", "kind": "mdn_floor"}
            | floor
        )
    for key, value in report["mdn"]["batched"].items():
        rows.append(
            {
                "method": f"MDN {report['chosen']} ({key.split('_us')[0].replace('_', ' ')})",
                "kind": "mdn_batched",
                "median_ms": value * 1e-3,
            }
        )
    for kind, stats in report["cosserat"].items():
        rows.append({"method": f"Cosserat rod, {kind.replace('_', ' ')}", "kind": kind} | stats)
    for entry in report["sweep"]:
        rows.append(
            {"method": f"MDN {entry['label']} (compiled, 1 call)", "kind": "sweep_single"}
            | entry["single"]
        )
    return rows


def format_timing(report: dict[str, Any]) -> str:
    """A plain-text summary of a :func:`time_kinematics` report: the table and the verdicts."""
    lines = [f"{'method':<46} {'median ms':>10} {'mean ms':>10} {'p95 ms':>10}"]
    for row in timing_table(report):
        mean = f"{row['mean_ms']:>10.4f}" if "mean_ms" in row else f"{'':>10}"
        p95 = f"{row['p95_ms']:>10.4f}" if "p95_ms" in row else f"{'':>10}"
        lines.append(f"{row['method']:<46} {row['median_ms']:>10.4f} {mean} {p95}")
    r = report["ratios"]
    lines.append(
        "ratios (median): Cosserat tension / MDN {:.1f}, displacement warm / MDN {:.1f}, "
        "cold / MDN {:.1f}; the paper: {:.2f} (means)".format(
            r["cosserat_tension_over_mdn_single"],
            r["cosserat_displacement_warm_over_mdn_single"],
            r["cosserat_displacement_cold_over_mdn_single"],
            report["paper"]["ratio"],
        )
    )
    if "cosserat_displacement_warm_over_mdn_floor" in r:
        lines.append(
            "at the floor of a compiled call (no arithmetic): displacement warm / MDN {:.1f}, "
            "tension / MDN {:.1f}".format(
                r["cosserat_displacement_warm_over_mdn_floor"],
                r["cosserat_tension_over_mdn_floor"],
            )
        )
    verdicts = ", ".join(
        f"{key} {'ok' if ok else 'MISSED'}" for key, ok in report["meets_targets"].items()
    )
    lines.append(f"targets: {verdicts}")
    lines.append(
        f"machine: {report['machine']['cpu']}, torch {report['machine']['torch']}, "
        f"numpy {report['machine']['numpy']}; stage {report['stage_seconds']:.1f} s"
    )
    return "\n".join(lines)


def timing_metrics(report: dict[str, Any]) -> dict[str, float]:
    """The MLflow metrics of a timing report (``timing.*``)."""
    metrics = {
        "timing.mdn_single_median_ms": report["mdn"]["single"]["median_ms"],
        "timing.mdn_single_mean_ms": report["mdn"]["single"]["mean_ms"],
        "timing.mdn_batched_us_per_configuration": report["mdn"]["batched"][
            "batch_all_us_per_configuration"
        ],
        "timing.mdn_floor_median_ms": report["mdn"]["floor"]["median_ms"],
        "timing.stage_seconds": report["stage_seconds"],
    }
    metrics |= {
        f"timing.cosserat_{k}_median_ms": v["median_ms"] for k, v in report["cosserat"].items()
    }
    return metrics | {f"timing.ratio_{k}": v for k, v in report["ratios"].items()}
