"""The command line: ``python -m core <verb> ...``, each verb a thin call into the library.

A ``TesseraError`` (bad input) is printed as one line on stderr with exit status 2;
no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from .errors import Interrupted, TesseraError


def _info(args) -> int:
    from .info import main

    return main(args.path)


def _demo(args) -> int:
    from .demo import main

    return main(args.out)


def _train(args) -> int:
    from .blocks.config import BlockwiseConfig
    from .config import dataclass_from_args, validate
    from .splat.trainer import train, training_device

    bcfg = dataclass_from_args(BlockwiseConfig, args)
    validate(bcfg)  # every option, the blockwise ones too, before any work
    if bcfg.blockwise:
        return _train_blocks(bcfg)
    cfg = bcfg.train
    training_device(cfg)  # an unusable --device fails here, before any work
    trainer = train(cfg)
    metrics = trainer.evaluate()
    if metrics and not cfg.progress_json:
        print(f"held-out PSNR {metrics['psnr']:.2f} dB, SSIM {metrics['ssim']:.4f} ({metrics['views']} views)")
    print(f"wrote {Path(cfg.out) / 'gaussians.ply'}", file=sys.stderr)
    return 0


def _train_blocks(bcfg) -> int:
    from .blocks.train import train_blocks
    from .launch import rank
    from .splat.evaluate import EvalConfig, evaluate_file

    ply = train_blocks(bcfg)
    if rank() != 0:  # under torchrun: rank 0 merges and evaluates
        print(f"rank {rank()}: blocks trained; rank 0 writes {ply}", file=sys.stderr)
        return 0
    cfg = bcfg.train
    # refined: the held-out photos at the poses OUT/cameras gives them, as the single trainer scores them
    scene = Path(cfg.out) / "cameras" if cfg.refine_poses else cfg.scene
    report = evaluate_file(EvalConfig(scene=scene, gaussians=ply, downscale=cfg.downscale,
                                      background=cfg.background, test_every=cfg.test_every))
    print(f"held-out PSNR {report['psnr']:.2f} dB, SSIM {report['ssim']:.4f} ({len(report['views'])} views)")
    return 0


def _eval(args) -> int:
    from .config import dataclass_from_args
    from .splat.evaluate import EvalConfig, evaluate_file

    report = evaluate_file(dataclass_from_args(EvalConfig, args))
    print(f"PSNR {report['psnr']:.2f} dB  SSIM {report['ssim']:.4f}  on {len(report['views'])} held-out views")
    return 0


def _sfm(args) -> int:
    from .config import dataclass_from_args
    from .sfm.config import SfmConfig
    from .sfm.pipeline import run_sfm, summary_line

    report = run_sfm(dataclass_from_args(SfmConfig, args))
    for name, why in report.get("skipped", {}).items():
        print(f"warning: skipped {name}: {why}", file=sys.stderr)
    for line in report.get("warnings", []):
        print(f"warning: {line}", file=sys.stderr)
    print(summary_line(report, args.out))
    return 0


def _register(args) -> int:
    import json

    from .config import dataclass_from_args
    from .register.pipeline import RegisterConfig, register

    cfg = dataclass_from_args(RegisterConfig, args)
    reg = register(cfg)
    print(f"registered {cfg.source} to {cfg.target}: overlap {reg.overlap:.0%}, fitness {reg.fitness:.2f}, "
          f"scale {reg.scale:.4f}, {sum(reg.seconds.values()):.1f} s", file=sys.stderr)
    if cfg.out is None:
        print(json.dumps({"target_from_source": reg.target_from_source.tolist()}))
    else:
        print(f"wrote {Path(cfg.out) / 'registration.json'}", file=sys.stderr)
    return 0


def _register_train(args) -> int:
    from .config import dataclass_from_args
    from .register.train_config import RegisterTrainConfig
    from .register.train_model import train

    cfg = dataclass_from_args(RegisterTrainConfig, args)
    meta = train(cfg)
    print(f"wrote {cfg.out} ({meta['seconds']:.0f} s, final loss {meta['loss'][-1]:.3f})", file=sys.stderr)
    return 0


class Parser(argparse.ArgumentParser):
    """Usage errors as one line naming the option (``error: argument --steps: ...``), exit 2."""

    def error(self, message: str):
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _verb(sub, name: str, cls, func, help_: str) -> None:
    """A subcommand whose options are generated from the dataclass ``cls``."""
    from .config import add_dataclass_arguments

    p = sub.add_parser(name, help=help_)
    add_dataclass_arguments(p, cls)
    p.set_defaults(func=func)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m core", description="Tessera reconstruction tools")
    sub = parser.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("info", help="summarise a PLY/.splat/.spz file, scene folder or COLMAP model")
    p.add_argument("path", type=Path)
    p.set_defaults(func=_info)
    from .blocks.config import BlockwiseConfig
    from .register.pipeline import RegisterConfig
    from .register.train_config import RegisterTrainConfig
    from .sfm.config import SfmConfig
    from .splat.evaluate import EvalConfig

    for name, cls, func, help_ in (
        ("train", BlockwiseConfig, _train, "train 3D Gaussians on a scene folder (block by block with --blocks K)"),
        ("eval", EvalConfig, _eval, "held-out PSNR/SSIM of trained Gaussians, renders and report"),
        ("sfm", SfmConfig, _sfm, "structure from motion: photos to a scene folder"),
        ("register", RegisterConfig, _register, "put a Gaussian field into another's frame (target_from_source)"),
        ("register-train", RegisterTrainConfig, _register_train, "train the learned registration's weights"),
    ):
        _verb(sub, name, cls, func, help_)
    p = sub.add_parser("demo", help="run the pipeline on an embedded demo scene")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.set_defaults(func=_demo)
    return parser


def _terminate(signum, frame):
    raise KeyboardInterrupt  # SIGTERM unwinds like Ctrl-C: claims released, work folders removed


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, or a usage error already printed as one line
        return e.code
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except Interrupted as e:
        print(f"interrupted: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("interrupted: nothing was kept (the output folder is as it was before the run)", file=sys.stderr)
        return 130
    except TesseraError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
