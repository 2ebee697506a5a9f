"""The ``tdcr-mdn`` command line: one entry point, one subcommand per capability.

Errors a user can cause print one line, ``tdcr-mdn: error: ...``, and exit with status 2, with
nothing on stdout and no partial file; results go to stdout as JSON, never with NaN or infinity.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.calibration import POINTS_PER_CONFIGURATION as CALIBRATION_POINTS
from tdcr_mdn.mdn.calibration import SAMPLES as CALIBRATION_SAMPLES

# Options whose value is a comma-separated list that may start with a minus sign: argparse
# would take "-0.01,0.02" for an option, so such values are joined as "--opt=value" first.
_LIST_OPTIONS = ("--tensions", "--displacements", "--gravity", "--tip-force", "--tip-moment")


MAX_SEED = 2**63 - 1  # numpy's seeds are non-negative; torch's fit in 64 bits


class _Parser(argparse.ArgumentParser):
    """argparse with the command's error contract: one line, ``tdcr-mdn: error: ...``, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"tdcr-mdn: error: {message} (see {self.prog} --help)\n")


def _integer(low: int, high: int | None = None, why: str = ""):
    """An argparse type: an integer in [low, high] (also written like 1e5; no upper bound when
    high is None); ``why`` is said when a value is above high."""

    def parse(text: str) -> int:
        try:
            value = float(text)
            if not value.is_integer():
                raise ValueError
            value = int(value) if abs(value) < 2**53 else int(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is below the minimum of {low}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(
                f"{value} is above the maximum of {high:g}{f' ({why})' if why else ''}"
            )
        return value

    return parse


def _positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive finite number")
    return value


def _print_json(data: object, compact: bool = False) -> None:
    """Print data as JSON on stdout, whole or not at all: TdcrError when it holds a number
    that is not finite."""
    try:
        text = json.dumps(data, indent=None if compact else 1, allow_nan=False)
    except ValueError:
        raise TdcrError("the result holds a number that is not finite; nothing printed") from None
    sys.stdout.write(text + "\n")


def _number_list(text: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of numbers"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        if args[i] in _LIST_OPTIONS and i + 1 < len(args) and args[i + 1].startswith("-"):
            out.append(f"{args[i]}={args[i + 1]}")
            i += 2
        else:
            out.append(args[i])
            i += 1
    return out


def _robot_shape(args: argparse.Namespace) -> int:
    from tdcr_mdn.robot import CosseratRod, load_robot_spec

    rod = CosseratRod(load_robot_spec(args.robot))
    loads = {"gravity": args.gravity, "tip_force": args.tip_force, "tip_moment": args.tip_moment}
    if args.tensions is not None:
        shape = rod.solve_tensions(args.tensions, **loads)
    else:
        shape = rod.solve_displacements(args.displacements, **loads)
    _print_json(shape.to_json(), args.compact)
    return 0


def _bag_to_points(args: argparse.Namespace) -> int:
    from tdcr_mdn.ingest.pointcloud import bag_to_points
    from tdcr_mdn.io import write_ply

    # Refused before reading: the PLY would replace the recording, or fail after the read.
    if os.path.isdir(args.out):
        raise TdcrError(f"{args.out}: is a folder; OUT.ply must be a file's path")
    if (
        os.path.exists(args.out)
        and os.path.exists(args.bag)
        and os.path.samefile(args.bag, args.out)
    ):
        raise TdcrError(f"{args.out}: is the input recording {args.bag}; give another OUT.ply")
    points, summary = bag_to_points(args.bag, args.frame)
    write_ply(args.out, points)
    _print_json({**summary, "out": args.out})
    return 0


def _check_model_out(out: str, dataset: str) -> None:
    """TdcrError unless ``out`` may become a model folder: not the dataset, nor holding it or
    inside it, and new, empty or an earlier model folder, where an output can be written."""
    from tdcr_mdn.io import check_replaceable, check_writable
    from tdcr_mdn.mdn.trained import MODEL_FILES

    target, data = os.path.realpath(out), os.path.realpath(dataset)
    if target == data or data.startswith(target + os.sep):
        raise TdcrError(f"--out {out}: holds the dataset {dataset}; give another folder")
    if target.startswith(data + os.sep):
        raise TdcrError(f"--out {out}: is inside the dataset {dataset}; give another folder")
    check_replaceable(out, MODEL_FILES, "model folder")
    check_writable(out)


def _pipeline_config(path: str | None) -> dict:
    """The pipeline config at ``path`` (None: an empty one), validated against the project's
    schema, whose defaults fill every key left out: the one source of the CLI's defaults."""
    from tdcr_mdn.schema import load_schema, load_yaml, validate

    schema = os.path.normpath(
        os.path.join(os.path.dirname(__file__), "../../workflow/schemas/config.schema.yaml")
    )
    if not os.path.isfile(schema):
        raise TdcrError(f"{schema}: the config schema is missing (a checkout of the project)")
    source = path or "the schema's defaults"
    return validate(load_yaml(path) if path else {}, load_schema(schema), source)


def _train(args: argparse.Namespace) -> int:
    from dataclasses import fields

    from tdcr_mdn.mdn.data import load_split, robot_limits
    from tdcr_mdn.mdn.settings import TrainSettings
    from tdcr_mdn.mdn.train import train
    from tdcr_mdn.mdn.trained import save_model

    # the pipeline's defaults (the schema's train section), each flag given replacing its own
    names = {f.name for f in fields(TrainSettings)} - {"components", "seed", "validation_seed"}
    defaults = {k: v for k, v in _pipeline_config(None)["train"].items() if k in names}
    overrides = {
        k: v
        for k, v in {
            "epochs": args.epochs,
            "hidden": args.hidden,
            "depth": args.depth,
            "learning_rate": args.learning_rate,
            "learning_rate_schedule": args.learning_rate_schedule,
            "patience": args.patience,
            "points_per_configuration": args.points_per_configuration,
            "batch_configurations": args.batch_configurations,
        }.items()
        if v is not None
    }
    settings = TrainSettings(components=args.components, seed=args.seed, **defaults | overrides)
    _check_model_out(args.out, args.dataset)  # before the training, which may take long
    data, metadata = load_split(args.dataset, "train")
    model = train(data, robot_limits(metadata), settings, threads=args.threads)
    save_model(model, args.out)
    _print_json(
        {
            "model": args.out,
            "components": settings.components,
            "best_val_nll": model.history["best_val_nll"],
            "best_epoch": model.history["best_epoch"],
            "train_seconds": model.history["train_seconds"],
        }
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from tdcr_mdn.mdn.calibration import calibration
    from tdcr_mdn.mdn.data import load_split
    from tdcr_mdn.mdn.train import dataset_nll
    from tdcr_mdn.mdn.trained import check_tendons, load_model

    model = load_model(args.model)
    data, metadata = load_split(args.dataset, args.split)
    check_tendons(model, metadata["n_tendons"], f"{args.dataset}/dataset.json")
    nll, points = dataset_nll(model, data)
    coverage = calibration(
        model,
        data,
        np.random.default_rng(args.seed),
        args.calibration_samples,
        args.calibration_points,
    )
    _print_json(
        {
            "nll": nll,
            "points": points,
            "configurations": len(data),
            "split": args.split,
            "units": "nats per point, metres",
            "calibration": coverage,
        }
    )
    return 0


def _gmm(args: argparse.Namespace) -> int:
    from tdcr_mdn.mdn.trained import load_model

    model = load_model(args.model)
    _print_json(model.gmm(model.check_displacements(args.displacements)).to_json())
    return 0


def _cap(text: str) -> float | None:
    """--max-total-pull: a positive number of metres, or "none" for no cap."""
    return None if text.strip().lower() == "none" else _positive_number(text)


def _cap_text(text: str) -> str:
    """--max-total-pull checked, kept as given (None, its default, means the config's)."""
    _cap(text)
    return text


def _ik(args: argparse.Namespace) -> int:
    from dataclasses import fields

    import numpy as np

    from tdcr_mdn.ik import IKSettings, LikelihoodIK, Support
    from tdcr_mdn.ingest.clouds import read_cloud
    from tdcr_mdn.mdn.trained import load_model

    # the stage's settings and support: a pipeline config's (the schema's defaults fill the rest)
    config = _pipeline_config(args.config)
    names = {f.name for f in fields(IKSettings)} - {"seed"}
    options = {k: v for k, v in config["ik"].items() if k in names}
    if args.reference:
        options["reference"] = True
    cap = config["simulation"]["grid"]["max_total_pull"]
    if args.max_total_pull is not None:
        cap = _cap(args.max_total_pull)
    points = read_cloud(args.points)
    model = load_model(args.model)
    support = Support(model.normalisation.limits, cap)
    solver = LikelihoodIK(model, IKSettings(**options, seed=args.seed), support)
    solution = solver.solve(points, rng=np.random.default_rng(args.seed))
    _print_json(solution.to_json())
    return 0


def _collision_probability(args: argparse.Namespace) -> int:
    import numpy as np

    from tdcr_mdn.mdn.gmm import GaussianMixture
    from tdcr_mdn.planning.collision import monte_carlo_state, state_bound
    from tdcr_mdn.planning.environment import load_environment

    gmm = GaussianMixture.read_json(args.gmm)
    environment = load_environment(args.mesh, args.free_space, None, check_base=False)
    bound, per_component = state_bound(gmm, environment, args.ball_radius)
    answer = {"bound": bound, "per_component": per_component.tolist(), "monte_carlo": None}
    if args.samples > 0:
        rng = np.random.default_rng(args.seed)
        mc = monte_carlo_state(gmm, environment, args.samples, rng)
        answer["monte_carlo"] = mc.estimate
        answer["monte_carlo_interval"] = [mc.low, mc.high]
    _print_json(answer)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="tdcr-mdn",
        description="Uncertainty-aware kinematics of tendon-driven continuum robots.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    shape = commands.add_parser(
        "robot-shape",
        help="Cosserat rod shape of a robot for tendon tensions or displacements (JSON)",
        description=(
            "Solve the Cosserat rod statics of the robot in ROBOT.yaml and print JSON: "
            '{"s", "positions", "rotations", "tendon_lengths", "tensions", "displacements"} '
            "in metres and newtons, base frame, nodes from base to tip."
        ),
    )
    shape.add_argument("--robot", required=True, metavar="ROBOT.yaml", help="robot spec")
    inputs = shape.add_mutually_exclusive_group(required=True)
    inputs.add_argument(
        "--tensions", type=_number_list, metavar="T1,T2,...", help="tendon tensions, N"
    )
    inputs.add_argument(
        "--displacements",
        type=_number_list,
        metavar="D1,D2,...",
        help="tendon displacements, m (positive = pulled)",
    )
    shape.add_argument(
        "--gravity",
        type=_number_list,
        metavar="GX,GY,GZ",
        help="gravity in the base frame, m/s^2 (default: none)",
    )
    shape.add_argument(
        "--tip-force",
        type=_number_list,
        metavar="FX,FY,FZ",
        help="external force at the tip, base frame, N",
    )
    shape.add_argument(
        "--tip-moment",
        type=_number_list,
        metavar="MX,MY,MZ",
        help="external moment at the tip, base frame, N m",
    )
    shape.add_argument("--compact", action="store_true", help="print JSON on one line")
    shape.set_defaults(handler=_robot_shape)

    bag = commands.add_parser(
        "bag-to-points",
        help="points of a RealSense recording's depth frames as a PLY file (camera frame)",
        description=(
            "Deproject every depth frame of a RealSense .bag or .db3 (or frame N) with the "
            "recording's own intrinsics (its distortion model, as librealsense deprojects it) and "
            "depth scale, write the points (m, the camera's optical frame: x right, y down, z "
            "forward) to OUT.ply, and print a JSON summary. A corrupt recording, one without "
            "depth, one that plays back fewer frames than it holds, or a distortion model "
            "librealsense cannot deproject (modified_brown_conrady) is an error."
        ),
    )
    bag.add_argument("bag", metavar="BAG", help="RealSense .bag or .db3 (with or without colour)")
    bag.add_argument("out", metavar="OUT.ply", help="where to write the points (not BAG)")
    bag.add_argument("--frame", type=_integer(0), metavar="N", help="only the frame numbered N")
    bag.set_defaults(handler=_bag_to_points)

    tr = commands.add_parser(
        "train",
        help="train a mixture density network on a dataset",
        description="Train on the train split of a dataset in the "
        "processed format (docs/dataset.md); writes a model folder. A setting not given "
        "takes the pipeline's default (the train section of "
        "workflow/schemas/config.schema.yaml).",
    )
    tr.add_argument("--dataset", required=True, metavar="DIR")
    # the hyperparameters' bounds are TrainSettings' (one place, the pipeline's too)
    tr.add_argument("--components", required=True, type=int, metavar="K")
    tr.add_argument(
        "--out",
        required=True,
        metavar="MODEL_DIR",
        help="a new or empty folder, or an earlier model folder (replaced)",
    )
    tr.add_argument("--epochs", type=int)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--hidden", type=int)
    tr.add_argument("--depth", type=int)
    tr.add_argument("--learning-rate", type=float, help="Adam's step size, in (0, 1]")
    tr.add_argument("--learning-rate-schedule", choices=["cosine", "constant"])
    tr.add_argument("--patience", type=int)
    tr.add_argument("--points-per-configuration", type=int)
    tr.add_argument("--batch-configurations", type=int)
    cores = os.cpu_count() or 1
    tr.add_argument(
        "--threads",
        type=_integer(1, cores, "the machine's cores"),
        default=1,
        help=f"torch's threads, 1 to {cores}",
    )
    tr.set_defaults(handler=_train)

    ev = commands.add_parser("evaluate", help="mean NLL per point of a model on a dataset (JSON)")
    ev.add_argument("--model", required=True, metavar="MODEL_DIR")
    ev.add_argument("--dataset", required=True, metavar="DIR")
    ev.add_argument("--split", default="test", choices=["train", "test", "offgrid"])
    ev.add_argument(
        "--calibration-samples",
        type=_integer(100, 1_000_000, "a million"),
        default=CALIBRATION_SAMPLES,
        help="mixture samples per configuration for the calibration's density thresholds",
    )
    ev.add_argument(
        "--calibration-points",
        type=_integer(10, 1_000_000, "a million"),
        default=CALIBRATION_POINTS,
        help="measured points per configuration for the calibration",
    )
    ev.add_argument("--seed", type=_integer(0, MAX_SEED), default=0, help="the calibration's draws")
    ev.set_defaults(handler=_evaluate)

    gm = commands.add_parser("gmm", help="the Gaussian mixture at one configuration (JSON, m)")
    gm.add_argument("--model", required=True, metavar="MODEL_DIR")
    gm.add_argument("--displacements", required=True, type=_number_list, metavar="D1,D2,...")
    gm.set_defaults(handler=_gmm)

    ik = commands.add_parser(
        "ik",
        help="inverse kinematics: the displacements that best explain a point cloud (JSON)",
        description=(
            "Find the tendon displacements within the model's limits that maximise the "
            "likelihood of the desired points (m, robot base frame) under the model's GMM "
            "(Eq. 11; SLSQP from several starts) inside the data's support, the limits and "
            "the total-pull cap, as the pipeline's IK stage does, and print JSON "
            '{"displacements": [m, ...], "nll": nats per point, "iterations": n}.'
        ),
    )
    ik.add_argument("--model", required=True, metavar="MODEL_DIR")
    ik.add_argument(
        "--points", required=True, metavar="CLOUD.ply", help="desired cloud (.ply/.pcd/.xyz/.npy)"
    )
    ik.add_argument(
        "--seed",
        type=_integer(0, MAX_SEED),
        default=0,
        help="seed of the starts and subsampling",
    )
    ik.add_argument(
        "--config",
        metavar="CONFIG.yaml",
        help="a pipeline config whose ik settings and simulation.grid.max_total_pull are used "
        "(default: the schema's defaults)",
    )
    ik.add_argument(
        "--max-total-pull",
        metavar="M",
        type=_cap_text,
        help="the support's cap on the summed positive displacement, m, or none "
        "(default: the config's simulation.grid.max_total_pull)",
    )
    ik.add_argument(
        "--reference",
        action="store_true",
        help="torch's autograd through the network instead of the compiled pass (slower)",
    )
    ik.set_defaults(handler=_ik)

    cp = commands.add_parser(
        "collision-probability",
        help="bound on the probability that a GMM's points leave free space (JSON)",
        description=(
            "The bound of Eq. 9 (after Patil et al.) on the probability that a point of the "
            "Gaussian mixture in GMM.json (the format `tdcr-mdn gmm` prints: weights, means, "
            "covariances in m) lies outside free space of the watertight MESH (same frame, m), "
            'and a Monte Carlo estimate; prints {"bound", "per_component", "monte_carlo"}.'
        ),
    )
    cp.add_argument("--gmm", required=True, metavar="GMM.json")
    cp.add_argument("--mesh", required=True, metavar="MESH", help="STL, OBJ or PLY, metres")
    cp.add_argument(
        "--free-space",
        choices=["inside", "outside"],
        default="inside",
        help="free space inside the mesh (a cavity) or outside it (obstacles); default inside",
    )
    cp.add_argument(
        "--samples",
        type=_integer(0),  # the upper bound is monte_carlo_state's
        default=100_000,
        help="Monte Carlo samples (0: none; default 1e5, at most 1e8)",
    )
    cp.add_argument("--ball-radius", type=_positive_number, default=6.0, help=argparse.SUPPRESS)
    cp.add_argument("--seed", type=_integer(0, MAX_SEED), default=0)
    cp.set_defaults(handler=_collision_probability)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        return args.handler(args)
    except TdcrError as error:
        parser.exit(2, f"tdcr-mdn: error: {error}\n")
    except BrokenPipeError:  # e.g. piped into `head`: not an error of ours
        sys.stderr.close()
        return 0
    except OSError as error:  # an input the system refuses to read (permissions, a folder)
        if error.errno is None:
            raise
        where = f"{error.filename}: " if error.filename else ""
        parser.exit(2, f"tdcr-mdn: error: {where}{error.strerror}\n")
    return 2


if __name__ == "__main__":
    sys.exit(main())
