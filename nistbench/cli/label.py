"""``nistbench label`` and the ``nistbench labels`` group: labeling runs (``nistbench.labeler``), and label sets
written from ground truth or a simulated annotator, checked, compared and reviewed (``nistbench.labels``). A label
set is named as ``nistbench.labels.labelset.named_labelset`` reads it: an annotator of the dataset, or a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import ROOT, Command, Group, error, names, on_interrupt, out, say, styled, typer_app

commands = typer_app()
labels_app = typer_app(cls=Group, help="Label sets: write from ground truth, check, compare annotators.",
                       no_args_is_help=True)


@commands.command("label", cls=Command,
                  short_help="Label runs from the terminal, shown in the Rerun viewer, or in one browser window.")
def label_(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    run: Annotated[Optional[str], typer.Option(help="Run to open (default: the first without labels).")] = None,
    annotator: Annotated[str, typer.Option(help="Your label set: labels/<dataset>/<annotator>/.")] = "default",
    prelabel: Annotated[Optional[str], typer.Option(help="Start from 'truth' (simulated runs), 'recorded' (the "
                                                         "belief a closed-loop run recorded: nistbench online) or "
                                                         "a saved estimator's predictions (a .nbm file "
                                                         "from nistbench fit).")]
    = None,
    connect: Annotated[Optional[str], typer.Option(help="A running viewer's URL (rerun+http://127.0.0.1:9876/proxy)"
                                                        "; default: spawn one on 127.0.0.1.")] = None,
    headless: Annotated[bool, typer.Option("--headless", show_default=False,
                                           help="Spawn the viewer without a window (scripts, CI); with --web, "
                                                "open no browser (the page's address is printed).")] = False,
    web: Annotated[bool, typer.Option("--web", show_default=False,
                                      help="Label in one browser window: the Rerun web viewer beside the label "
                                           "panel, every key working there, served on 127.0.0.1.")] = False,
    port: Annotated[Optional[int], typer.Option(min=1, max=65535, help="With --web: the page's port on "
                                                                       "127.0.0.1 (default: a free one).")]
    = None,
    root: Annotated[Path, ROOT] = Path("labels"),
) -> None:
    """Label runs with keys in the terminal (arrows move the cursor, 1-7 set states, ? for help), shown in the
    Rerun viewer, whose cursor follows; or, with --web, in one browser page. Labels are saved after every
    change (the previous version kept as .bak) and each change is logged in <run>.edits.jsonl."""
    from nistbench.labeler.app import label

    on_interrupt("every change was already saved")
    label(dataset, annotator=annotator, root=root, run=run, prelabel=prelabel, connect=connect,
          headless=headless, web=web, port=port, say=say)


commands.add_typer(labels_app, name="labels", short_help="Label sets: from ground truth, check, agreement.")

_SIM_DATASET = typer.Argument(metavar="DATASET", help="A simulated dataset folder (its runs carry ground truth).")


@labels_app.command("from-truth", cls=Command,
                    short_help="Write a label set from a simulated dataset's ground truth.")
def labels_from_truth(
    dataset: Annotated[Path, _SIM_DATASET],
    annotator: Annotated[str, typer.Option(help="Name of the label set.")] = "truth",
    root: Annotated[Path, ROOT] = Path("labels"),
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Replace existing files (kept as .bak).")] = False,
) -> None:
    """Write the label set of a simulated dataset from its ground truth."""
    from nistbench.dataset import Dataset
    from nistbench.labels import from_truth
    from nistbench.labels.labelset import named_labelset

    ds = Dataset.open(dataset)
    labelset = named_labelset(annotator, dataset, root)
    written = from_truth(ds, labelset.folder, overwrite=overwrite, progress=True)
    out.print(f"wrote {len(written)} label file(s) to {labelset.folder}")


@labels_app.command("simulate", cls=Command,
                    short_help="Write a simulated annotator's label set from the ground truth.")
def labels_simulate(
    dataset: Annotated[Path, _SIM_DATASET],
    name: Annotated[str, typer.Option(help="Name of the label set (its annotator).")] = "sim-annotator",
    seed: Annotated[int, typer.Option(help="The annotator: its bias, and with each run's id that run's noise.")]
    = 0,
    noise_scale: Annotated[float, typer.Option(help="Multiplies the boundary spreads and the bias (0: confusions "
                                                    "only; 2.4 and 6: the spreads of BEOID and Breakfast).")]
    = 1.0,
    root: Annotated[Path, ROOT] = Path("labels"),
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Replace existing simulated files (kept as .bak); a person's "
                                                 "labels are never replaced.")] = False,
) -> None:
    """Write a simulated annotator's labels of a simulated dataset: its ground truth with each boundary a
    little off and a few states taken for their neighbours (docs/labeling.md, "A simulated annotator")."""
    from nistbench.dataset import Dataset
    from nistbench.labels.annotator import AnnotatorModel, simulate
    from nistbench.labels.labelset import named_labelset

    model = AnnotatorModel(noise_scale=noise_scale)
    ds = Dataset.open(dataset)
    labelset = named_labelset(name, dataset, root)
    r = simulate(ds, labelset.folder, model, seed=seed, overwrite=overwrite, progress=True)
    out.print(f"wrote {len(r.written)} label file(s) to {labelset.folder}: bias {r.bias_s:+.3f} s, {r.moved} of "
              f"{r.boundaries} boundaries moved, {r.confused} of {r.truth_segments} segments confused")


@labels_app.command("check", cls=Command,
                    short_help="Every run labelled, no gaps, transitions the domain allows.")
def labels_check(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    annotator: Annotated[str, typer.Option(help="Label set to check.")] = "truth",
    root: Annotated[Path, ROOT] = Path("labels"),
    domain: Annotated[str, typer.Option(help="Domain spec: a name or a YAML file.")] = "insertion",
) -> None:
    """Every run labelled, no gaps or overlaps, known states, transitions the domain allows; exit 2 if not."""
    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labels.labelset import check, named_labelset

    ds = Dataset.open(dataset)
    labelset = named_labelset(annotator, dataset, root)
    problems = check(ds, labelset.folder, load_domain(domain))
    if not problems:
        out.print(styled(("ok", "green"), f" {labelset.folder}: {len(ds.run_ids)} runs labelled, no problems"))
        return
    for path, found in problems.items():
        for p in found:
            error("error:", f"{path}: {p}")
    raise typer.Exit(2)


@labels_app.command("agree", cls=Command,
                    short_help="Agreement of two label sets: kappa, per-state F1, boundaries.")
def labels_agree(
    a: Annotated[str, typer.Argument(metavar="A", help="First label set (annotator name, or a folder).")],
    b: Annotated[str, typer.Argument(metavar="B", help="Second label set (annotator name, or a folder).")],
    dataset: Annotated[Path, typer.Option("--dataset", help="Dataset folder the labels are for.")],
    root: Annotated[Path, ROOT] = Path("labels"),
    domain: Annotated[str, typer.Option(help="Domain spec: a name or a YAML file.")] = "insertion",
    tolerance: Annotated[float, typer.Option(help="Boundary F1: seconds within which a boundary of B matches one "
                                                  "of A.")] = 0.5,
) -> None:
    """Frame agreement, Cohen's kappa, per-state F1, boundary offsets and boundary F1 of B against A; both sets
    are checked first (as by `labels check`, over the runs both label) and any problem is an error line,
    exit 2."""
    from rich.table import Table

    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labels.agreement import agreement
    from nistbench.labels.labelset import LabelProblems, named_labelset

    ds = Dataset.open(dataset)
    try:
        r = agreement(ds, named_labelset(a, dataset, root), named_labelset(b, dataset, root), load_domain(domain),
                      tolerance_s=tolerance)
    except LabelProblems as exc:
        for line in exc.lines:
            error("error:", line)
        raise typer.Exit(2) from None
    out.print(f"{r['runs']} runs, {r['frames']} frames: agreement {r['agreement']:.3f}, Cohen's kappa "
              f"{r['kappa']:.3f}, mean F1 {r['mean_f1']:.3f}")
    out.print(f"boundaries: {r['boundaries']} ({r['unmatched']} unmatched), offset |b - a| median "
              f"{r['offset_median_s']:.2f} s, mean {r['offset_mean_s']:.2f} s, max {r['offset_max_s']:.2f} s; "
              f"signed median {r['offset_signed_median_s']:+.2f} s")
    out.print(f"boundary F1 at {r['boundary_tolerance_s']:g} s: {r['boundary_f1']:.3f} (precision "
              f"{r['boundary_precision']:.3f}, recall {r['boundary_recall']:.3f}; {r['boundaries_matched']} "
              f"matched of {r['boundaries']} in A and {r['boundaries_b']} in B)")
    table = Table("state", "precision", "recall", "F1", "frames (A)")
    for state, m in r["per_state"].items():
        table.add_row(state, f"{m['precision']:.3f}", f"{m['recall']:.3f}", f"{m['f1']:.3f}", str(m["support"]))
    out.print(table)


@labels_app.command("review", cls=Command,
                    short_help="Review queue: runs and frames by a model's uncertainty or annotators' disagreement.")
def labels_review(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    model: Annotated[Optional[Path], typer.Option(help="A saved estimator (.nbm, nistbench fit): runs and frames "
                                                       "by its uncertainty.")] = None,
    annotators: Annotated[Optional[str], typer.Option(help="Two or more label sets, comma-separated (names under "
                                                           "labels/<dataset>/ or folders): by their "
                                                           "disagreement.")] = None,
    annotator: Annotated[str, typer.Option(help="Your label set, which the review writes.")] = "review",
    top: Annotated[Optional[int], typer.Option(min=1, help="Only the first N runs of the queue.")] = None,
    list_only: Annotated[bool, typer.Option("--list", show_default=False,
                                            help="Print the queue and exit; open nothing.")] = False,
    out_file: Annotated[Optional[Path], typer.Option("--out", help="Also write the queue as JSON here.")] = None,
    web: Annotated[bool, typer.Option("--web", show_default=False, help="Review in one browser window (as label "
                                                                        "--web).")] = False,
    headless: Annotated[bool, typer.Option("--headless", show_default=False,
                                           help="Viewer without a window; with --web, open no browser.")] = False,
    root: Annotated[Path, ROOT] = Path("labels"),
) -> None:
    """Order the runs by a model's uncertainty (--model) or by disagreement between annotators (--annotators),
    print the queue, and open the runs in that order, each at its first flagged frame; c jumps to the next
    flagged frame and says why it is flagged. With --model the runs start from its labels (as --prelabel)."""
    from rich.table import Table

    from nistbench.labeler.app import label
    from nistbench.labeler.queue import ReviewOptionError, review_queue, write_queue

    try:
        queue = review_queue(dataset, model=model, annotators=names(annotators) if annotators is not None else None,
                             annotator=annotator, root=root, top=top, progress=True)
    except ReviewOptionError as exc:  # shown as the usage error it is
        raise typer.BadParameter(exc.message, param_hint=exc.option) from None
    items, kind = queue.items, queue.kind
    table = Table("#", "run", kind, "flagged frames", "first", title=f"review queue: {len(items)} run(s) by {kind}")
    for i, r in enumerate(items, 1):
        table.add_row(str(i), r.run_id, f"{r.score:.3f}", f"{len(r.frames)} of {r.n_frames}",
                      str(int(r.frames[0])) if len(r.frames) else "-")
    out.print(table)
    if out_file is not None:
        write_queue(out_file, queue)
        out.print(f"wrote {out_file}")
    if list_only:
        return
    if not items:
        out.print("the review queue is empty: nothing to open")
        return
    on_interrupt("every change was already saved")
    label(dataset, annotator=annotator, root=root, prelabel=str(model) if model is not None else None,
          headless=headless, web=web, say=say, run_ids=[r.run_id for r in items],
          review={r.run_id: r for r in items})
