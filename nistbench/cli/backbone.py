"""The ``nistbench backbone`` group: the shipped SimCLR backbone pretrained again (``nistbench.sim.pretraining``),
a backbone's architecture and provenance (``nistbench.estimation.backbone``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from nistbench.cli.common import DEFAULT_BACKBONE, Command, Group, on_interrupt, out, say, typer_app

commands = typer_app()
backbone_app = typer_app(cls=Group, no_args_is_help=True,
                         help="Image backbones: pretrain the shipped SimCLR network, inspect a checkpoint.")
commands.add_typer(backbone_app, name="backbone", short_help="Image backbones: pretrain, inspect.")


@backbone_app.command("pretrain", cls=Command,
                      short_help="Reproduce the shipped SimCLR backbone.")
def backbone_pretrain(
    out_path: Annotated[Path, typer.Option("--out", help="Weights file to write.")]
    = Path("nistbench/estimation/weights/nist-simclr.pt"),
    data: Annotated[Path, typer.Option(help="Folder for the pretraining runs (recorded, or resumed).")]
    = Path("data/nist-simclr-pretrain"),
    epochs: Annotated[int, typer.Option(min=1, help="SimCLR epochs.")] = 25,
    jobs: Annotated[int, typer.Option(min=1, help="Simulation worker processes.")] = 2,
) -> None:
    """Record the pretraining runs (seeds disjoint from the benchmark datasets) and train the backbone with
    SimCLR; the defaults reproduce the shipped weights."""
    from nistbench.estimation.simclr import SimCLRConfig
    from nistbench.sim.pretraining import pretrain_backbone

    on_interrupt(f"recorded pretraining runs in {data} are kept; the same command resumes")
    path = pretrain_backbone(out_path, dataset_dir=data, config=SimCLRConfig(epochs=epochs), jobs=jobs,
                             progress=True, log=say)
    out.print(f"wrote {path}")


@backbone_app.command("info", cls=Command,
                      short_help="A backbone's architecture, sizes and provenance.")
def backbone_info(spec: Annotated[str, typer.Argument(metavar="SPEC",
                                                      help="'nist-simclr', 'imagenet-mobilenetv2' or a checkpoint "
                                                          "file.")] = DEFAULT_BACKBONE
                  ) -> None:
    """Architecture, embedding size, input size and provenance of a backbone."""
    from nistbench.estimation.backbone import load_backbone

    b = load_backbone(spec)
    out.print(f"{b.name}: {b.info.get('architecture', 'small-resnet')}, embedding {b.dim}, input {b.input_px} px, "
              f"fingerprint {b.fingerprint}")
    for key in ("method", "images", "final_loss", "train_seconds", "command", "weights", "sha256"):
        if key in b.info:
            out.print(f"  {key}: {b.info[key]}")
