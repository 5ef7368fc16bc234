"""Train DeepFuseNet and its companion models: ``python train.py`` (see ``--help``).

With no arguments every stage (bottleneck, autoencoder, finetune, fuse on the sample plants18
patches, generated into ``plants18/sample`` if missing; segment, the dense segmenter, on the
sample's scenes) is trained and the run folder is
``runs/<UTC timestamp>``; ``runs/latest`` is then a symbolic link to it. ``--resume`` without
``--out`` continues ``runs/latest``. ``--resume`` restores the run's recorded settings
(``RUN/args.json``): ``python train.py --resume --out RUN`` alone continues it; options given
explicitly that conflict with the recorded ones are refused, by name.

``--recipe`` picks how the patch stages train (:mod:`deepfusenet.training.recipe`): ``kit`` (the
default and the recommended recipe for a few hundred pairs: pooled heads, AdamW, label
smoothing, best epoch restored, early stopping, warm-up fine-tuning, joint fusion; precision
``auto``), ``thesis`` (Appendix A.11-A.14 as written; ``--thesis-slips`` adds A.14's
``initial_epoch`` slip) or ``legacy`` (what train.py trained before recipes). Options given
explicitly (``--epochs``, ``--batch-size``, ``--head``, ...) override the recipe's values;
``run.json["recipe"]`` holds the resolved recipe and ``sources``, which option won where.

``--weights auto`` (the default) uses ImageNet when Keras has the file cached or can download
it, otherwise random initialisation; one line at the start and at the end says which.

Other modes:

- ``python train.py --check-data --data DIR``: validate a dataset and exit (0 when usable);
- ``python train.py --compare RUN --scenes DIR [--out DIR ...]``: DeepFuseNet masks against MNDVI
  and TRF. :func:`main` hands such a command line, whole, to :func:`deepfusenet.scenes.compare.main`
  before its own parser runs (the comparison's options are listed by
  ``python -m deepfusenet.scenes.compare -h``; the ``--help`` of train.py names the mode).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

REPO_ROOT = Path(__file__).resolve().parent
RUNS = Path("runs")
STAGES = ("bottleneck", "autoencoder", "finetune", "fuse", "segment")
EPOCH_OPTIONS = ("bottleneck", "autoencoder", "safe_cnn", "finetune", "fuse", "segment")
# the option that makes train.py the comparison's command line (see main)
COMPARE = "--compare"


class DefaultsUnlessNoneFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default, except ``None`` (those options take the recipe's value and
    their help says so)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None:
            return action.help or ""
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """The command line of train.py."""
    from deepfusenet.training.recipe import HEADS, RECIPES
    from deepfusenet.training.run_info import SEGMENTER_ARCHS
    from deepfusenet.training.trainer import DEFAULT_EPOCHS, RECIPE_STAGES

    parser = argparse.ArgumentParser(
        prog="train.py",
        description=(
            "Train the DeepFuseNet kit: bottleneck top models (A.11), sparse autoencoders + "
            "SAFE-CNN (3.3.4), fine-tuned streams (A.13), the merged DeepFuseNet (A.14) and the "
            "dense two-stream segmenter (segment)."
        ),
        formatter_class=DefaultsUnlessNoneFormatter,
        epilog=(
            f"comparison: python train.py {COMPARE} RUN --scenes DIR [--out DIR ...] is handed, "
            "whole, to deepfusenet.scenes.compare before this parser runs (its options: "
            "python -m deepfusenet.scenes.compare -h)"
        ),
    )
    data = parser.add_argument_group("data")
    data.add_argument(
        "--data",
        type=Path,
        default=None,
        help="plants18-layout dataset root (default: the sample plants18/sample, generated "
        "if missing)",
    )
    data.add_argument(
        "--check-data", action="store_true", help="validate --data, print a summary, exit"
    )
    data.add_argument(
        "--vegetation-classes",
        nargs="+",
        default=None,
        metavar="CLASS",
        help="classes counted as vegetation in TPR/FPR (default: all but non_vegetation)",
    )

    model = parser.add_argument_group("model")
    model.add_argument(
        "--backbone",
        default="vgg16",
        choices=["vgg16", "resnet50", "resnet101", "resnet152"],
        help="conv base of each stream",
    )
    model.add_argument(
        "--weights",
        default="auto",
        help="auto (ImageNet when cached or downloadable, otherwise random initialisation), "
        "imagenet (download; fails offline), none (random) or a .h5/.weights.h5/.keras file of "
        "the base",
    )
    model.add_argument("--image-size", type=int, default=224, help="input side S in pixels")

    training = parser.add_argument_group("training")
    training.add_argument(
        "--recipe",
        default="kit",
        choices=RECIPES,
        help="how the bottleneck, finetune and fuse stages train: kit (recommended, few hundred "
        "pairs), thesis (A.11-A.14 as written) or legacy (train.py before recipes); options whose "
        "default reads 'the recipe's' take the chosen recipe's value",
    )
    training.add_argument(
        "--thesis-slips",
        action="store_true",
        help="with --recipe thesis: also A.14's slip (initial_epoch == epochs), so the infrared "
        "stream's head trains 1 epoch and is never fine-tuned",
    )
    training.add_argument(
        "--head", default=None, choices=HEADS, help="stream heads: Flatten (A.11) or global "
        "average pooling (default: the recipe's)"
    )  # fmt: skip
    training.add_argument(
        "--weight-decay", type=float, default=None, help="decoupled weight decay of every "
        "recipe fit (default: the recipe's)"
    )  # fmt: skip
    training.add_argument(
        "--bottleneck-weight-decays", type=float, nargs="+", default=None, metavar="WD",
        help="bottleneck heads: one fit per weight decay, the best on the validation split kept "
        "(accuracy, then loss; never the test split); default: the recipe's single value"
    )  # fmt: skip
    training.add_argument(
        "--label-smoothing", type=float, default=None, help="label smoothing of every recipe "
        "fit (default: the recipe's)"
    )  # fmt: skip
    training.add_argument(
        "--patience", type=int, default=None, help="early stopping: epochs without a better "
        "validation accuracy (default: the recipe's)"
    )  # fmt: skip
    training.add_argument(
        "--fuse-last-block",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the fuse stage also trains each stream's last block and head jointly with the "
        "fusion head (default: the recipe's)",
    )
    training.add_argument(
        "--probe-init",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the bottleneck heads (and SAFE-CNN) start as the run's linear probe of their own "
        "features, and that start competes as epoch 0 for the best epoch (default: the "
        "recipe's; on in kit)",
    )
    training.add_argument(
        "--stages",
        nargs="+",
        default=list(STAGES),
        choices=STAGES,
        help="stages to run (always in the order bottleneck, autoencoder, finetune, fuse, segment)",
    )
    training.add_argument(
        "--epochs", type=int, default=None, help="epochs of every stage (overrides the below)"
    )
    for name in EPOCH_OPTIONS:
        recipe_stage = name in RECIPE_STAGES
        training.add_argument(
            f"--{name.replace('_', '-')}-epochs",
            type=int,
            default=None if recipe_stage else DEFAULT_EPOCHS[name],
            help=f"epochs of the {name} model(s)" + (" (default: the recipe's)" * recipe_stage),
        )
    training.add_argument(
        "--batch-size", type=int, default=None, help="batch size (default: the recipe's per "
        "fit; 16 for feature extraction and the autoencoder stage)"
    )  # fmt: skip
    training.add_argument(
        "--augmented-copies",
        type=int,
        default=3,
        help="augmented passes over the training split cached for fine-tuning and fusion",
    )
    training.add_argument(
        "--sparsity-target", type=float, default=0.05, help="rho of eq. 26-27 (SAFE)"
    )
    training.add_argument(
        "--sparsity-weight", type=float, default=3.0, help="beta of eq. 27 (SAFE)"
    )
    training.add_argument(
        "--code-input-size",
        type=int,
        default=64,
        help="side the autoencoders resize their input to",
    )
    training.add_argument(
        "--precision",
        default=None,
        choices=["auto", "fp32", "bf16"],
        help="precision of the patch stages; bf16 = Keras mixed_bfloat16 (fast on CPUs with "
        "AMX); auto = bf16 where the CPU has AMX, fp32 elsewhere (default: auto with --recipe "
        "kit, fp32 with thesis and legacy)",
    )
    training.add_argument("--seed", type=int, default=0)
    training.add_argument(
        "--no-deterministic",
        action="store_true",
        help="do not enable TensorFlow's deterministic ops",
    )

    segment = parser.add_argument_group("segment stage (the dense segmenter)")
    segment.add_argument(
        "--segment-scenes",
        type=Path,
        default=None,
        metavar="DIR",
        help="scene folder (visual/, ir/, masks/) (default: the scenes/ of --data; the sample's)",
    )
    segment.add_argument(
        "--split",
        default=None,
        help="scenes per split, e.g. train:1-14,val:15-17,test:18-20 (numbers, ranges or names; "
        "default: by scene number, the last eighth test, the eighth before it val)",
    )
    segment.add_argument(
        "--segmenter-arch",
        default="compact",
        choices=SEGMENTER_ARCHS,
        help="the dense segmenter: compact (light depthwise-separable encoders trained from "
        "scratch, 5.7 GFLOP per 640x480 pair; on the sample as accurate as vgg16 in a quarter "
        "of its training time, docs/benchmarks.md) or vgg16 (two VGG16 encoders, --weights, "
        "--encoder-blocks, --freeze-blocks; 238.7 GFLOP at 3 blocks)",
    )
    segment.add_argument("--crop", type=int, default=128, help="side of the training crops, px")
    segment.add_argument("--segment-steps", type=int, default=25, help="steps per epoch")
    segment.add_argument("--segment-batch-size", type=int, default=8, help="crops per step")
    segment.add_argument(
        "--encoder-blocks",
        type=int,
        default=3,
        help="VGG16 blocks per encoder (1-5; --segmenter-arch vgg16 only)",
    )
    segment.add_argument(
        "--freeze-blocks",
        type=int,
        default=2,
        help="lowest encoder blocks left untrained (--segmenter-arch vgg16 only)",
    )
    segment.add_argument(
        "--modality-dropout",
        type=float,
        default=0.0,
        metavar="P",
        help="chance that a training crop loses one stream (a camera down)",
    )
    segment.add_argument(
        "--segment-precision",
        default="auto",
        choices=["auto", "fp32", "bf16"],
        help="precision of the segment stage; auto = bf16 where the CPU has AMX, fp32 elsewhere "
        "(bf16 is emulated and ~10x slower without AMX); a --resume may change it while the "
        "stage has not begun",
    )
    segment.add_argument(
        "--registration",
        type=Path,
        metavar="REG_JSON",
        help="reg.json of python -m preprocessing.register: warp the scenes' thermal frames onto "
        "the visual ones (recorded in run.json, carried into the ONNX export)",
    )

    run = parser.add_argument_group("run folder")
    run.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: runs/<UTC timestamp>; with --resume: runs/latest)",
    )
    run.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out with its recorded settings (args.json)",
    )
    run.add_argument(
        "--restart-stage",
        nargs="+",
        default=[],
        choices=STAGES,
        metavar="STAGE",
        help="with --resume: drop these stages' epoch checkpoints and train them from epoch 0",
    )
    run.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="feature cache folder (default: RUN/cache); share one between runs to reuse it",
    )
    run.add_argument(
        "--strategy",
        default="default",
        choices=["default", "mirrored", "multiworker"],
        help="tf.distribute strategy (multiworker reads TF_CONFIG)",
    )
    run.add_argument("--quiet", action="store_true", help="no per-epoch lines from Keras")

    return parser


def _default_out(resume: bool) -> Path:
    if resume:
        latest = RUNS / "latest"
        if not latest.exists():
            raise SystemExit("error: --resume without --out needs runs/latest; pass --out RUN")
        return latest.resolve()
    return RUNS / time.strftime("%Y%m%d-%H%M%S", time.gmtime())


def _link_latest(out: Path) -> None:
    """Point runs/latest at ``out`` (atomic symlink swap) when ``out`` is under runs/."""
    try:
        if out.resolve().parent != RUNS.resolve():
            return
        temp = RUNS / f".latest-{os.getpid()}"
        temp.unlink(missing_ok=True)
        temp.symlink_to(out.name)
        os.replace(temp, RUNS / "latest")
    except OSError as error:
        print(f"note: could not update runs/latest ({error})", file=sys.stderr)


# TrainConfig fields set by each option (dest) whose name differs from the field's
OPTION_FIELDS = {
    "split": "segment_split",
    "no_deterministic": "deterministic",
    "quiet": "verbose",
    "restart_stage": "restart_stages",
    **{f"{name}_epochs": f"epochs:{name}" for name in EPOCH_OPTIONS},
}
# fields a resumed run may change (how long and how it runs, which stages, not what it trains)
RESUMABLE_CHANGES = (
    "out",
    "resume",
    "stages",
    "epochs",
    "verbose",
    "strategy",
    "cache_dir",
    "restart_stages",
    # checked by the trainer: only stages not yet begun (or restarted) take a new precision
    "precision",
    "segment_precision",
)
PATH_FIELDS = ("data", "segment_scenes")
# fields that belong to this command line only, never restored from args.json
COMMAND_LINE_ONLY = ("out", "resume", "restart_stages")


def explicit_options(argv: list[str]) -> dict[str, str]:
    """``{TrainConfig field: option as typed}`` of the options given explicitly in ``argv``."""
    parser = build_parser()
    for action in parser._actions:
        action.default = argparse.SUPPRESS
    given = vars(parser.parse_args(argv))
    options = {
        action.dest: action.option_strings[-1]
        for action in parser._actions
        if action.option_strings
    }
    return {OPTION_FIELDS.get(dest, dest): options[dest] for dest in given}


def resumed_config(config, recorded: dict, explicit: dict[str, str]):
    """``config`` with every field not given explicitly taken from the run's ``args.json``.

    Parameters
    ----------
    config : TrainConfig from the command line
    recorded : the interrupted run's ``args.json`` (a TrainConfig as a dict)
    explicit : :func:`explicit_options` of the command line

    Raises
    ------
    ValueError
        An explicit option conflicts with the recorded setting (the message names each option,
        the recorded and the given value).
    """
    from dataclasses import fields, replace

    def same(name: str, first, second) -> bool:
        if name in PATH_FIELDS and first is not None and second is not None:
            return Path(first).resolve() == Path(second).resolve()
        return first == second

    values = {}
    conflicts = []
    for item in fields(config):
        mine = getattr(config, item.name)
        if (
            item.name not in recorded
            or item.name in COMMAND_LINE_ONLY
            or item.name in RESUMABLE_CHANGES
            and item.name in explicit
        ):
            values[item.name] = mine
        elif item.name in explicit and not same(item.name, recorded[item.name], mine):
            conflicts.append(f"{explicit[item.name]} {mine!r} (recorded: {recorded[item.name]!r})")
        else:
            values[item.name] = recorded[item.name]
    if "epochs" not in explicit and isinstance(recorded.get("epochs"), dict):
        # --<stage>-epochs given alone change that stage's count, the others stay as recorded
        values["epochs"] = {
            **recorded["epochs"],
            **{
                key.split(":", 1)[1]: config.epochs[key.split(":", 1)[1]]
                for key in explicit
                if key.startswith("epochs:")
            },
        }
    if conflicts:
        raise ValueError(
            f"--resume {config.out}: {'; '.join(conflicts)} differ from the interrupted run's "
            "args.json; leave these options out to continue it as recorded, or start a new run "
            "with another --out"
        )
    values.update(out=config.out, resume=True)
    return replace(config, **values)


def config_from_args(args: argparse.Namespace, explicit: dict[str, str] | None = None):
    """TrainConfig from parsed arguments (resolving --data and --out defaults).

    With ``--resume``, the run's ``args.json`` (when there is one) gives every setting that
    ``explicit`` (:func:`explicit_options`) does not name (:func:`resumed_config`).
    """
    from deepfusenet.training.run_folder import read_json
    from deepfusenet.training.trainer import TrainConfig

    out = args.out if args.out is not None else _default_out(args.resume)
    recorded = read_json(Path(out) / "args.json") if args.resume else None
    if recorded is not None:
        # a run from before recipes trained the legacy recipe, whatever today's default
        from deepfusenet.training.trainer import RECIPE_BEFORE_RECIPES

        # ... and, from before --segmenter-arch, the VGG16 segmenter
        recorded = {"recipe": RECIPE_BEFORE_RECIPES, "segmenter_arch": "vgg16", **recorded}
    if recorded is not None and args.data is None:
        data = recorded.get("data")  # not the sample unless the run trained on it
    elif args.data is None:
        from plants18 import ensure_sample

        data = ensure_sample()
    else:
        data = args.data
    scenes = args.segment_scenes
    if scenes is None and "segment" in args.stages:
        scenes = Path(data) / "scenes"
    # the recipe stages' counts only where given: the recipe sets the others
    given = {
        name: (args.epochs if args.epochs is not None else getattr(args, f"{name}_epochs"))
        for name in EPOCH_OPTIONS
    }
    epochs = {name: value for name, value in given.items() if value is not None}
    precision = args.precision or ("auto" if args.recipe == "kit" else "fp32")
    config = TrainConfig(
        data=str(data),
        out=str(out),
        stages=list(args.stages),
        epochs=epochs,
        batch_size=args.batch_size,
        image_size=args.image_size,
        weights=args.weights,
        backbone=args.backbone,
        precision=precision,
        seed=args.seed,
        resume=args.resume,
        vegetation_classes=args.vegetation_classes,
        strategy=args.strategy,
        cache_dir=str(args.cache_dir) if args.cache_dir else None,
        augmented_copies=args.augmented_copies,
        sparsity_target=args.sparsity_target,
        sparsity_weight=args.sparsity_weight,
        code_input_size=args.code_input_size,
        deterministic=not args.no_deterministic,
        verbose=0 if args.quiet else 2,
        segment_scenes=str(scenes) if scenes is not None else None,
        segment_split=args.split,
        crop=args.crop,
        segment_batch_size=args.segment_batch_size,
        segment_steps=args.segment_steps,
        segmenter_arch=args.segmenter_arch,
        encoder_blocks=args.encoder_blocks,
        freeze_blocks=args.freeze_blocks,
        modality_dropout=args.modality_dropout,
        segment_precision=args.segment_precision,
        registration=str(args.registration) if args.registration is not None else None,
        restart_stages=list(args.restart_stage),
        recipe=args.recipe,
        head=args.head,
        weight_decay=args.weight_decay,
        bottleneck_weight_decays=args.bottleneck_weight_decays,
        label_smoothing=args.label_smoothing,
        patience=args.patience,
        fuse_last_block=args.fuse_last_block,
        probe_init=args.probe_init,
        thesis_slips=args.thesis_slips,
    )
    if recorded is None:
        return config
    return resumed_config(config, recorded, explicit or {})


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # the comparison has its own parser (with --scenes, --window, ...): it gets the whole line
    if COMPARE in argv or any(arg.startswith(f"{COMPARE}=") for arg in argv):
        from deepfusenet.scenes.compare import main as compare_main

        return compare_main(argv)
    args = build_parser().parse_args(argv)
    if args.check_data:
        if args.data is None:
            print("error: --check-data needs --data DIR", file=sys.stderr)
            return 2
        from deepfusenet.data.check_data import check_data

        return check_data(args.data)

    # tf.function retracing notices (one predict per split/stream) are expected here, not a problem
    logging.getLogger("tensorflow").setLevel(logging.ERROR)
    from deepfusenet.data.dataset import DatasetError
    from deepfusenet.models.backbone import WeightsUnavailableError
    from deepfusenet.training.tf_log_filter import dropping_known_tf_noise
    from deepfusenet.training.trainer import run_training

    try:
        config = config_from_args(args, explicit_options(argv))
        print(f"train.py: run folder {config.out}", flush=True)
        started = time.perf_counter()
        with dropping_known_tf_noise():  # one false TensorFlow error line (tf_log_filter)
            metrics = run_training(config)
    except (WeightsUnavailableError, DatasetError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.out is None:
        _link_latest(Path(config.out))
    summary = ", ".join(
        f"{name} {values['accuracy']:.3f}"
        for name, values in metrics.items()
        if "accuracy" in values
    )
    accuracy = f"; test accuracy: {summary}" if summary else ""
    print(f"train.py: done in {time.perf_counter() - started:.1f} s{accuracy}")
    if "segmenter" in metrics:
        scores = metrics["segmenter"]
        print(
            f"train.py: segmenter pooled test IoU {scores['iou']:.3f} at threshold "
            f"{scores['threshold']:.2f} (chosen on val)"
        )
    print(f"train.py: models, metrics.json and plots/ in {config.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
