"""The report page: the Jinja2 template shipped with the package, filled with the stages'
values; every value is escaped text, every figure embedded with its caption."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from importlib import resources
from pathlib import Path

import pytest
from conftest import REPO
from jinja2 import UndefinedError
from PIL import Image

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.report.page import FIGURE_CAPTIONS, render
from tdcr_mdn.report.stage_times import rule_stages, stage_times


def _values() -> dict:
    """The smallest set of stage outputs the page reads: one model, one IK method."""
    mean = {"mean_ms": 0.02, "median_ms": 0.019}
    bound = {"bound": 0.12, "bound_holds": True}
    monte_carlo = {"estimate": 0.05, "low": 0.04, "high": 0.06}
    return {
        "dataset": {
            "split": {"train": 2277, "test": 253},
            "provenance": {"captures": 2530, "configurations": 2530, "points": 1_000_000},
        },
        "raw": {"captures": 2530, "cameras": ["left", "right"]},
        "selection": {"components": 5, "reason": "the fewest within tolerance", "test_nll": -9.5},
        "models": [
            {
                "combination": "default",
                "components": 5,
                "test_nll": -9.51234,
                "best_val_nll": -9.6,
                "collapse": {"collapsed": False, "weight_min": [0.1, 0.2]},
                "train_seconds": 120.4,
            }
        ],
        "timing": {
            "mdn": {"single": mean, "single_torch": mean, "floor": mean},
            "cosserat": {
                "tension": mean,
                "displacement_warm": mean,
                "displacement_cold": mean,
            },
            "ratios": {
                "cosserat_tension_over_mdn_single_mean": 12.0,
                "cosserat_displacement_warm_over_mdn_single_mean": 30.0,
            },
            "sweep": [
                {
                    "label": "K5",
                    "components": 5,
                    "single": {"median_ms": 0.02},
                    "batch_all_us_per_configuration": 1.5,
                }
            ],
            "machine": {"cpu": "a CPU", "logical_cores": 2, "torch": "2.13.0", "numpy": "2"},
        },
        "ik": {
            "cases": 253,
            "ik_ms": {"median": 41.7},
            "methods": {"ik": {"nll_min": -12.0, "nll_max": -10.0, "median_nll": -11.0}},
        },
        "planning": {
            "nominal": {**bound, "monte_carlo": monte_carlo},
            "optimised": {**bound, "monte_carlo": monte_carlo, "accepted_iterations": 3},
            # a file name with markup in it: text on the page, never markup
            "environment": {"source": "room <b>&</b> 'a' \"b\".ply", "triangles": 12345},
            "roadmap": {"nodes": 40, "edges": 90},
            "history": [{}] * 5,
            "state_bound_ms": 1.234,
            "seconds": {"total": 9.87},
        },
        "calibration": {},
        "stages": [
            {
                "stage": "timing",
                "rules": ["timing"],
                "jobs": 1,
                "job_seconds": 5.0,
                "longest_job_seconds": 5.0,
                "peak_rss_mb": 300.0,
            }
        ],
    }


class _Page(HTMLParser):
    """The page's tables (rows of cell text), figures (id, src, caption) and text."""

    def __init__(self, page: str):
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self.figures: list[dict[str, str]] = []
        self.text: list[str] = []
        self._cell: list[str] | None = None
        self.feed(page)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "figure":
            self.figures.append({"id": attrs["id"]})
        elif tag == "img":
            self.figures[-1]["src"] = attrs["src"]
        elif tag == "figcaption":
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "figcaption":
            self.figures[-1]["caption"] = "".join(self._cell)
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


@pytest.fixture
def figure(tmp_path) -> Path:
    path = tmp_path / "fig4.png"
    Image.new("RGB", (4, 3), "white").save(path)
    return path


def test_the_template_ships_with_the_package():
    template = resources.files("tdcr_mdn").joinpath("templates", "report.html.j2")
    assert "{{ table(" in template.read_text()


def test_the_page_holds_every_table_and_figure_with_the_values_as_text(figure, tmp_path):
    page = render(_values(), {"fig4": figure}, "config/small.yaml", tmp_path)
    parsed = _Page(page)
    text = "".join(parsed.text)
    # the claims, stages, sweep, timing and IK tables, each with its header row
    assert [len(t) for t in parsed.tables] == [1 + 10, 2, 2, 2, 2]
    claims = {row[0]: row for row in parsed.tables[0][1:]}
    assert claims["Dataset: train / test configurations"][1:3] == [
        "2,277 / 253",
        "2,277 / 253 (1 captures each, 1,000,000 points)",
    ]
    assert parsed.tables[1][1] == ["timing", "timing", "1", "5", "5", "300"]
    assert parsed.tables[2][1] == ["default", "5", "-9.5123", "-9.6000", "False", "0.1", "120"]
    assert parsed.tables[3][1] == ["K5", "5", "20.0", "1.50"]
    # the prose's values, and the environment's name as text: its markup escaped
    assert "Raw data: 2,530 captures from 2 cameras." in text
    assert "Medians over 253 test cases; IK solve 42 ms median per case." in text
    assert "room <b>&</b> 'a' \"b\".ply, 12,345 triangles; roadmap 40 nodes, 90 edges" in text
    assert "5 BO iterations, 3 accepted; state bound 1.23 ms median; stage 9.9 s." in text
    assert "<b>" not in page and "room &lt;b&gt;&amp;&lt;/b&gt; &#39;a&#39; &#34;b&#34;" in page
    assert re.search(r"Generated \d{4}-\d\d-\d\d \d\d:\d\d UTC from config/small.yaml", text)
    # the figure, embedded, with its caption; its id in single quotes (tests/test_workflow.py)
    assert parsed.figures == [
        {
            "id": "fig4",
            "src": parsed.figures[0]["src"],
            "caption": FIGURE_CAPTIONS["fig4"],
        }
    ]
    assert parsed.figures[0]["src"].startswith("data:image/png;base64,iVBOR")
    assert "<figure id='fig4'>" in page and page.endswith("</figure>\n</body></html>")


def test_a_missing_value_or_a_figure_that_is_no_png_is_an_error(figure, tmp_path):
    values = _values()
    del values["planning"]["roadmap"]["edges"]
    with pytest.raises(UndefinedError, match="edges"):
        render(values, {}, "config", tmp_path)
    (tmp_path / "fig.png").write_text("not an image")
    with pytest.raises(TdcrError, match="not a PNG image"):
        render(_values(), {"fig4": tmp_path / "fig.png"}, "config", tmp_path)


def test_the_claims_show_ik_timing_registration_and_the_registered_model(tmp_path):
    values = _values()
    values["ik"]["timing"] = {
        "cases": 32,
        "compiled": {"median_ms": 9.68, "p95_ms": 13.7},
        "reference": {"median_ms": 29.5, "p95_ms": 48.4},
        "speedup_median": 3.05,
        "max_nll_difference": 1.7e-5,
        "max_displacement_difference_mm": 0.0052,
    }
    pose = {"before": {"translation_mm": 2.0, "rotation_deg": 0.2}}
    values["dataset"]["registration"] = {
        "enabled": True,
        "reference_camera": "left",
        "cameras": {
            "left": {"misregistration": {**pose, "after": pose["before"]}},
            "right": {
                "misregistration": {**pose, "after": {"translation_mm": 0.31, "rotation_deg": 0.05}}
            },
        },
    }
    values["selection"]["registered_model"] = {
        "name": "tdcr-mdn",
        "version": 3,
        "alias": "chosen",
        "uri": "models:/tdcr-mdn@chosen",
    }
    parsed = _Page(render(values, {}, "config/small.yaml", tmp_path))
    claims = {row[0]: row[2] for row in parsed.tables[0][1:]}
    assert len(parsed.tables[0]) == 1 + 10 + 3  # the reference camera has no row of its own
    assert claims[
        "IK: time per solve, one process, the same 32 test cases "
        "(compiled network / torch's autograd)"
    ] == (
        "median 9.7 / 29.5 ms, p95 13.7 / 48.4 ms (3.0x); answers apart by at most "
        "1.7e-05 nats per point and 0.005 mm"
    )
    assert claims["Camera misregistration, right against its true pose (registration on)"] == (
        "cameras.yaml 2.00 mm, 0.200 deg; used by ingestion 0.31 mm, 0.050 deg"
    )
    assert claims["The chosen model in MLflow's registry"] == (
        "tdcr-mdn version 3, alias chosen (models:/tdcr-mdn@chosen)"
    )


def _benchmark(path: Path, *seconds_and_rss: tuple[float, str]) -> None:
    """A Snakemake benchmark file: one row per repeat (here: per job)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [f"{s}\t0:00:01\t{rss}" for s, rss in seconds_and_rss]
    path.write_text("\n".join(["s\th:m:s\tmax_rss", *rows]) + "\n")


def test_the_stages_are_the_rules_that_ran_under_the_rule_files_that_define_them(tmp_path):
    """A rule is under the stage of its rule file, the stages in the Snakefile's order; a rule
    that left no benchmark file is not shown, one no rule file defines is a stage of its own."""
    rules = tmp_path / "workflow" / "rules"
    rules.mkdir(parents=True)
    (rules / "simulate.smk").write_text(
        "rule plan:\n    output: 'a'\n\nrule shard:\n    output: 'b'\n"
    )
    (rules / "ingest.smk").write_text("# no rule here ran\nrule unused:\n    output: 'c'\n")
    (rules / "train.smk").write_text("checkpoint train_model:\n    output: 'd'\n")
    (tmp_path / "Snakefile").write_text(
        'include: "workflow/rules/train.smk"\ninclude: "workflow/rules/simulate.smk"\n'
        'include: "workflow/rules/ingest.smk"\n'
    )
    stages = rule_stages(tmp_path / "Snakefile")
    assert stages == {
        "train_model": "train",
        "plan": "simulate",
        "shard": "simulate",
        "unused": "ingest",
    }
    benchmarks = tmp_path / "benchmarks"
    _benchmark(benchmarks / "shard" / "shard0.tsv", (2.0, "100.5"))
    _benchmark(benchmarks / "shard" / "shard1.tsv", (3.0, "NA"))
    _benchmark(benchmarks / "plan.tsv", (1.0, "50"))
    _benchmark(benchmarks / "train_model" / "K2.tsv", (10.0, "300"))
    _benchmark(benchmarks / "elsewhere.tsv", (0.5, "-"))
    assert stage_times(benchmarks, stages) == [
        {
            "stage": "train",
            "rules": ["train_model"],
            "jobs": 1,
            "job_seconds": 10.0,
            "longest_job_seconds": 10.0,
            "peak_rss_mb": 300.0,
        },
        {
            "stage": "simulate",
            "rules": ["plan", "shard"],
            "jobs": 3,
            "job_seconds": 6.0,
            "longest_job_seconds": 3.0,
            "peak_rss_mb": 100.5,
        },
        {
            "stage": "elsewhere",
            "rules": ["elsewhere"],
            "jobs": 1,
            "job_seconds": 0.5,
            "longest_job_seconds": 0.5,
            "peak_rss_mb": 0.0,
        },
    ]
    assert stage_times(tmp_path / "none") == []


def test_every_rule_of_this_workflow_has_the_stage_of_its_rule_file():
    stages = rule_stages(REPO / "Snakefile")
    for rule_file in (REPO / "workflow" / "rules").glob("*.smk"):
        for line in rule_file.read_text().splitlines():
            if line.startswith(("rule ", "checkpoint ")):
                assert stages[line.split()[1].rstrip(":")] == rule_file.stem, line
    assert list(dict.fromkeys(stages.values()))[:3] == ["robot", "simulate", "raw"]
