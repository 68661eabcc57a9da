"""The ``i2pbench`` command line: thin wrappers over the pipeline functions."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Reproducible image-to-point-cloud registration benchmarks.")
prepare_app = typer.Typer(no_args_is_help=True, help="Build fragments and pairs from a raw dataset.")
bench_app = typer.Typer(no_args_is_help=True, help="Speed benchmarks that print figures.")
app.add_typer(prepare_app, name="prepare")
app.add_typer(bench_app, name="bench")
console = Console()


def _print_summary(result) -> None:
    s = result.summary
    table = Table(title=f"prepared {s['protocol']['name']} v{s['protocol']['version']} -> {result.out}")
    table.add_column("item")
    table.add_column("value", justify="right")
    f = s["frames"]
    table.add_row("frames found", str(f["found"]))
    table.add_row("frames valid", str(f["valid"]))
    table.add_row("frames skipped", str(f["skipped"]) + (
        " (" + ", ".join(f"{k}: {v}" for k, v in f["skipped_by_reason"].items()) + ")" if f["skipped"] else ""))
    if f["outside_protocol"]:
        table.add_row("frames outside the protocol's splits", str(f["outside_protocol"]))
    if f["in_dropped_partial_windows"]:
        table.add_row("frames in dropped partial windows", str(f["in_dropped_partial_windows"]))
    fr = s["fragments"]
    table.add_row("fragments", f"{fr['written']} (points {fr['points_min']}-{fr['points_max']}, "
                               f"median {fr['points_median']:.0f})")
    if fr["empty_not_written"]:
        table.add_row("empty fragments (not written)", str(len(fr["empty_not_written"])))
    for split in ("train", "val", "test"):
        table.add_row(f"pairs {split}", str(s["pairs"][split]))
    c = s["candidates"]
    table.add_row("candidate pairs", f"{c['total']} ({c['culled_below_threshold']} culled by bounding box)")
    t = s.get("timings", {})
    if t:
        table.add_row("time", f"{t['total_s']:.1f} s ({t['frames_per_s']:.1f} frames/s)")
    console.print(table)
    for note in s["sequences_left_out"]:
        console.print(f"[yellow]left out[/] {note['scene']}/{note['sequence']}: {note['reason']}")


def _run_prepare(raw: Path, out: Path, protocol: str, workers: int, export: bool):
    from .datasets import DatasetLayoutError
    from .prepare import PrepareError, prepare
    from .protocol import load_protocol

    try:
        card = load_protocol(protocol)
        result = prepare(raw, out, card, workers=workers, export_matr_metadata=export)
    except (DatasetLayoutError, PrepareError, FileNotFoundError, ValueError) as exc:
        console.print(f"[red]error:[/] {exc}", soft_wrap=True)
        raise typer.Exit(2) from None
    _print_summary(result)
    return result


@prepare_app.command("7scenes")
def prepare_7scenes(
    raw: Path = typer.Option(..., help="7-Scenes root (holding <scene>/seq-XX folders)"),
    out: Optional[Path] = typer.Option(None, help="output folder (default data/<protocol>)"),
    protocol: str = typer.Option("7scenes", help="protocol card name or .toml path (7scenes, 7scenes-mini)"),
    workers: int = typer.Option(2, help="worker processes"),
    export_matr_metadata: bool = typer.Option(False, help="also write metadata/*.pkl for the reference code"),
):
    """Prepare Microsoft 7-Scenes (or any data in its layout)."""
    _run_prepare(raw, out or Path("data") / Path(protocol).stem, protocol, workers, export_matr_metadata)


@prepare_app.command("rgbdv2")
def prepare_rgbdv2(
    raw: Path = typer.Option(..., help="RGB-D Scenes V2 root (3DMatch-release or UW layout)"),
    out: Optional[Path] = typer.Option(None, help="output folder (default data/<protocol>)"),
    protocol: str = typer.Option("rgbdv2", help="protocol card name or .toml path"),
    workers: int = typer.Option(2, help="worker processes"),
    export_matr_metadata: bool = typer.Option(False, help="also write metadata/*.pkl for the reference code"),
):
    """Prepare UW RGB-D Scenes V2."""
    _run_prepare(raw, out or Path("data") / Path(protocol).stem, protocol, workers, export_matr_metadata)


@prepare_app.command("synthetic")
def prepare_synthetic(
    out: Path = typer.Option(Path("data/synthetic"), help="output folder; raw renders go to OUT/raw"),
    scenes: Optional[int] = typer.Option(None, help="number of rooms (card default 3)"),
    seed: Optional[int] = typer.Option(None, help="generator seed (card default 0)"),
    frames: Optional[int] = typer.Option(None, help="frames per sequence (card default 100)"),
    sequences: Optional[int] = typer.Option(None, help="sequences per room (card default 3)"),
    misregistration: bool = typer.Option(False, help="7-Scenes-like colour/depth offset"),
    workers: int = typer.Option(2, help="worker processes"),
    figures: Optional[Path] = typer.Option(Path("reports/figures"), help="where to save the contact sheet"),
    export_matr_metadata: bool = typer.Option(False, help="also write metadata/*.pkl for the reference code"),
):
    """Render the built-in synthetic benchmark in the 7-Scenes layout, then prepare it."""
    from .datasets.synthetic import SyntheticConfig, render_dataset
    from .protocol import load_protocol

    card = load_protocol("synthetic")
    cfg = SyntheticConfig.from_protocol(card, scenes=scenes, seed=seed, frames=frames, sequences=sequences,
                                        misregistration=misregistration or None)
    raw = out / "raw"
    stats = render_dataset(raw, cfg, workers=workers)
    console.print(f"rendered {stats['frames']} frames ({stats['rendered']} new) in {stats['seconds']:.1f} s "
                  f"-> {raw}")
    result = _run_prepare(raw, out, "synthetic", workers, export_matr_metadata)
    if figures is not None:
        from .figures import contact_sheet

        path = contact_sheet(out, figures / "synthetic_contact_sheet.png", title="i2pbench synthetic benchmark")
        console.print(f"contact sheet: {path}")


@app.command("protocols")
def list_protocols():
    """List the shipped protocol cards."""
    from .protocol import available_protocols, load_protocol

    table = Table(title="protocol cards")
    for col in ("name", "version", "description"):
        table.add_column(col)
    for name in available_protocols():
        p = load_protocol(name)
        table.add_row(name, p.version, p.data.get("description", ""))
    console.print(table)


@app.command("contact-sheet")
def contact_sheet_cmd(
    data: Path = typer.Option(..., help="a prepared folder"),
    out: Path = typer.Option(..., help="PNG to write"),
    title: str = typer.Option("", help="figure title"),
):
    """Save a contact sheet (frames, depth, one fragment projected into its image) of a prepared folder."""
    from .figures import contact_sheet

    console.print(f"contact sheet: {contact_sheet(data, out, title=title or str(data))}")


@bench_app.command("prepare")
def bench_prepare(
    raw: Path = typer.Option(..., help="raw 7-Scenes-layout root"),
    protocol: str = typer.Option("7scenes-mini", help="protocol card"),
    repeats: int = typer.Option(3, help="fresh runs; the median is reported"),
    workers: int = typer.Option(2, help="worker processes"),
    fusion: Optional[str] = typer.Option(None, help="override pairs.fusion (backproject or tsdf)"),
):
    """End-to-end prepare time on fresh output folders (frames/s, median of repeats)."""
    from .bench import bench_prepare as run

    run(raw, protocol, repeats, workers, fusion, console)


@bench_app.command("synthetic")
def bench_synthetic(
    frames: int = typer.Option(50, help="frames to render"),
    repeats: int = typer.Option(3, help="runs; the median is reported"),
    workers: int = typer.Option(2, help="worker processes"),
):
    """Synthetic rendering speed (frames/s, median of repeats)."""
    from .bench import bench_synthetic as run

    run(frames, repeats, workers, console)


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
