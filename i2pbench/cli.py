"""The ``i2pbench`` command line: thin wrappers over the pipeline functions."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Reproducible image-to-point-cloud registration benchmarks.")
prepare_app = typer.Typer(no_args_is_help=True, help="Build fragments and pairs from a raw dataset.")
bench_app = typer.Typer(no_args_is_help=True, help="Speed benchmarks that print figures.")
app.add_typer(prepare_app, name="prepare")
experiment_app = typer.Typer(no_args_is_help=True, help="Experiments as files (experiments/*.toml).")
results_app = typer.Typer(no_args_is_help=True, help="Committed results (results/) and the pages built from them.")
app.add_typer(bench_app, name="bench")
app.add_typer(experiment_app, name="experiment")
app.add_typer(results_app, name="results")
zoo_app = typer.Typer(no_args_is_help=True, help="Add a trained run to the model zoo (checkpoints/zoo.toml); "
                      "`i2pbench models` lists it.")
app.add_typer(zoo_app, name="zoo")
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
    for warning in s.get("warnings", []):
        console.print(f"[yellow]warning:[/] {warning}", soft_wrap=True)


def _run_prepare(raw: Path, out: Path, protocol: str, workers: int, export: bool):
    from .datasets import DatasetLayoutError
    from .prepare import PrepareError, prepare
    from .protocol import load_protocol

    try:
        card = load_protocol(protocol)
        result = prepare(raw, out, card, workers=workers, export_matr_metadata=export)
    except (DatasetLayoutError, PrepareError, OSError, ValueError) as exc:  # OSError: unwritable --out, ...
        console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(2) from None
    _print_summary(result)
    return result


# where each dataset is published, for the message when its raw folder is missing
_DOWNLOADS = {
    "7scenes": ("7-Scenes", "https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/"),
    "rgbdv2": ("rgbd-scenes-v2", "https://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2/"),
}


def _raw_folder(raw: Optional[Path], dataset: str) -> Path:
    """--raw, else $I2PBENCH_DATA/<the dataset's usual folder name>; a missing folder is one line
    saying where the dataset is downloaded."""
    import os

    folder, url = _DOWNLOADS.get(dataset, (None, None))
    if raw is None:
        root = os.environ.get("I2PBENCH_DATA")
        if not root or folder is None:
            _fail(f"give --raw DIR (the raw {dataset} folder)" + (f", or set I2PBENCH_DATA to the folder that holds "
                                                                   f"{folder}/" if folder else ""))
        raw = Path(root) / folder
    if not raw.is_dir():
        _fail(f"{raw}: does not exist" + (f"; download the dataset from {url} and unpack it there "
                                           "(or point --raw / I2PBENCH_DATA at it)" if url else ""))
    return raw


def _prepare_command(dataset: str, default_protocol: str, doc: str, raw_help: str, protocol_help: str):
    """One `prepare <dataset>` subcommand: the same options and code path for every raw format;
    the protocol card decides the layout, split and pair rule."""

    def command(
        raw: Optional[Path] = typer.Option(None, help=raw_help),
        protocol: str = typer.Option(default_protocol, help=protocol_help),
        out: Optional[Path] = typer.Option(None, help="output folder (default data/<protocol>)"),
        workers: int = typer.Option(2, help="worker processes"),
        export_matr_metadata: bool = typer.Option(False, help="also write metadata/*.pkl for the reference code"),
    ):
        raw = _raw_folder(raw, dataset)
        _run_prepare(raw, out or Path("data") / Path(protocol).stem, protocol, workers, export_matr_metadata)

    command.__doc__ = doc
    prepare_app.command(dataset)(command)


_prepare_command("7scenes", "7scenes", "Prepare Microsoft 7-Scenes (or any data in its layout).",
                 "7-Scenes root holding <scene>/seq-XX folders (default $I2PBENCH_DATA/7-Scenes)",
                 "protocol card name or .toml path (7scenes, 7scenes-mini, ...)")
_prepare_command("rgbdv2", "rgbdv2", "Prepare UW RGB-D Scenes V2.",
                 "RGB-D Scenes V2 root, 3DMatch-release or UW layout (default $I2PBENCH_DATA/rgbd-scenes-v2)",
                 "protocol card name or .toml path")
_prepare_command("rgbd", "rgbd", "Prepare your own RGB-D sequences (any scene / sequence names) with the 7-Scenes "
                 "pair rule.", "root holding <scene>/<sequence>/frame-XXXXXX.{color.png|color.jpg,depth.png,pose.txt}",
                 "card (copy protocols/rgbd.toml, edit its [split] and depth lines)")


@prepare_app.command("synthetic")
def prepare_synthetic(
    out: Optional[Path] = typer.Option(None, help="output folder (default data/<protocol>); raw renders go to OUT/raw"),
    protocol: str = typer.Option("synthetic", help="card: synthetic (small, the demo's) or synthetic-train "
                                 "(training scale: fine surface detail, 5x train queries, 2 unseen test rooms)"),
    scenes: Optional[int] = typer.Option(None, help="number of rooms (card default 3)"),
    seed: Optional[int] = typer.Option(None, help="generator seed (card default 0)"),
    frames: Optional[int] = typer.Option(None, help="frames per sequence (card default 100)"),
    sequences: Optional[int] = typer.Option(None, help="sequences per room (card default 3)"),
    misregistration: bool = typer.Option(False, help="7-Scenes-like colour/depth offset"),
    workers: int = typer.Option(2, help="worker processes"),
    figures: Optional[Path] = typer.Option(None, help="where to save the contact sheet (default: OUT)"),
    export_matr_metadata: bool = typer.Option(False, help="also write metadata/*.pkl for the reference code"),
):
    """Render the built-in synthetic benchmark in the 7-Scenes layout, then prepare it."""
    from .datasets.synthetic import RenderedConfigMismatch, SyntheticConfig, render_dataset
    from .protocol import load_protocol

    try:
        card = load_protocol(protocol)
        if "synthetic" not in card.data:
            raise ValueError(f"protocol {protocol!r} has no [synthetic] section (try synthetic or synthetic-train)")
        cfg = SyntheticConfig.from_protocol(card, scenes=scenes, seed=seed, frames=frames, sequences=sequences,
                                            misregistration=misregistration or None)
    except (FileNotFoundError, ValueError) as exc:
        _fail(str(exc))
    out = out or Path("data") / Path(protocol).stem
    raw = out / "raw"
    try:
        stats = render_dataset(raw, cfg, workers=workers)
    except RenderedConfigMismatch as exc:
        _fail(str(exc))
    console.print(f"rendered {stats['frames']} frames ({stats['rendered']} new) in {stats['seconds']:.1f} s "
                  f"= {stats['frames_per_s']:.1f} frames/s -> {raw}")
    _run_prepare(raw, out, protocol, workers, export_matr_metadata)
    from .figures import contact_sheet

    path = contact_sheet(out, (figures or out) / f"{Path(protocol).stem}_contact_sheet.png",
                         title=f"i2pbench {Path(protocol).stem} benchmark")
    console.print(f"contact sheet: {path}")


@app.command("protocols")
def list_protocols(
    keys: bool = typer.Option(False, "--keys", help="list every key a card may hold, with type, default and help"),
    check: Optional[Path] = typer.Option(None, help="parse this card and report the first problem (exit 2)"),
):
    """List the shipped protocol cards (or their keys, or check a card of your own)."""
    from .protocol import available_protocols, load_protocol
    from .protocol_spec import describe_card

    if check is not None:
        try:
            p = load_protocol(check)
        except (OSError, ValueError) as exc:
            _fail(str(exc))
        console.print(f"{check}: card {p.name!r} v{p.version} is valid ({p.dataset.format}, split rule {p.split.rule})")
        return
    if keys:
        for section, rows in describe_card().items():
            table = Table(title=escape(f"[{section}]"))
            for col in ("key", "type", "default", "help"):
                table.add_column(col)
            for row in rows:
                table.add_row(row["name"], row["type"], repr(row["default"]), row["help"])
            console.print(table)
        return
    table = Table(title="protocol cards")
    for col in ("name", "version", "description"):
        table.add_column(col)
    for name in available_protocols():
        p = load_protocol(name)
        table.add_row(name, p.version, p.description)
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


def _parse_params(items: list[str]) -> dict:
    """``key=value`` strings -> dict, values read as JSON when they parse (numbers, booleans)."""
    import json

    out = {}
    for item in items or []:
        if "=" not in item:
            raise typer.BadParameter(f"--param wants key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def _split_label(item: str) -> tuple[Path, str]:
    """``DIR:LABEL`` -> (DIR, LABEL); a path that exists (or has no colon) keeps an empty label."""
    path, _, label = item.partition(":") if ":" in item and not Path(item).exists() else (item, "", "")
    return Path(path), label


SOLVERS = ("opencv", "pycolmap")


def _fail(message: str) -> None:
    """A user error: one red line, exit code 2, no traceback."""
    console.print(f"[red]error:[/] {escape(message)}", soft_wrap=True)
    raise typer.Exit(2)


def _writable_output(out: Path, kind: str, overwrite: bool, holds_output=None) -> None:
    """The one rule of every command that writes (``--out``): a ``kind`` ("file" or "folder") path
    that is not the other kind, inside a folder this process may write, and, unless ``overwrite``,
    not already holding a previous output (``holds_output(out)`` for a folder; existence for a file)."""
    import os

    if kind == "file" and out.is_dir():
        _fail(f"--out {out}: is a folder; give a file name")
    if kind == "folder" and out.exists() and not out.is_dir():
        _fail(f"--out {out}: is a file; give a folder")
    existing = out.is_file() if kind == "file" else (out.is_dir() and holds_output is not None and holds_output(out))
    if existing and not overwrite:
        _fail(f"--out {out}: already holds a previous output; pass --overwrite to replace it, or another --out")
    probe = out if out.is_dir() else out.parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        _fail(f"--out {out}: {probe} is not writable")


def _parse_occlusion(text: str) -> list[float]:
    """``0.2,0.4`` -> [0.0, 0.2, 0.4] (level 0 always added); each ratio finite, 0 <= r < 1."""
    import math

    levels = {0.0}
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        try:
            r = float(item)
        except ValueError:
            _fail(f"--occlusion: {item!r} is not a number (expected ratios like 0.2,0.4,0.6)")
        if not math.isfinite(r) or not 0.0 <= r < 1.0:
            _fail(f"--occlusion: {item} is outside [0, 1) (the share of points removed)")
        levels.add(r)
    return sorted(levels)


def _check_run_options(solver: str, ransac_seeds: int) -> None:
    if solver not in SOLVERS:
        _fail(f"--solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    if ransac_seeds < 1:
        _fail(f"--ransac-seeds must be >= 1, got {ransac_seeds}")


def _check_device(device: str) -> None:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        _fail(f"--device {device}: this machine has no CUDA device torch can use (torch {torch.__version__}); "
              "use --device cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        _fail(f"--device {device!r}: expected cpu or cuda[:N]")


def _parse_shard(shard: Optional[str]) -> tuple[int, int]:
    import os

    if shard:
        try:
            i, n = (int(x) for x in shard.split("/"))
        except ValueError:
            _fail(f"--shard wants i/n with integers, e.g. 0/4, got {shard!r}")
        if not 0 <= i < n:
            raise typer.BadParameter(f"--shard i/n needs 0 <= i < n, got {shard}")
        return i, n
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:  # torchrun / torch.distributed launchers
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    return 0, 1


def _print_eval(ev_dir: Path) -> None:
    import json

    s = json.loads((ev_dir / "summary.json").read_text())
    m = s["matcher"]
    tag = " [ORACLE]" if s.get("oracle") else ""
    table = Table(title=f"{m['name']}{tag} on {s['protocol']['name']} {s['split']}, occlusion {s['occlusion']:g}, "
                        f"solver {s['settings']['solver']}")
    for col in ("scene", "pairs", "IR %", "FMR %", "RR %", "RRE deg", "RTE cm"):
        table.add_column(col, justify="right" if col != "scene" else "left")

    def fmt(v, scale=100.0):
        return "-" if v is None else f"{scale * v:.1f}"

    for scene, v in s.get("per_scene", {}).items():
        table.add_row(scene, str(v["pairs"]), fmt(v["ir"]), fmt(v["fmr"]), fmt(v["rr"]), fmt(v["rre_deg"], 1),
                      fmt(v["rte_m"]))
    for label, key in (("mean over scenes", "mean_over_scenes"), ("mean over pairs", "mean_over_pairs")):
        if key in s:
            v = s[key]
            table.add_row(f"[bold]{label}", str(s["pairs"]), fmt(v["ir"]), fmt(v["fmr"]), fmt(v["rr"]),
                          fmt(v["rre_deg"], 1), fmt(v["rte_m"]))
    console.print(table)
    seeds = s.get("rr_over_ransac_seeds")
    if seeds and len(seeds["per_seed"]) > 1:
        console.print(f"RR over {len(seeds['per_seed'])} RANSAC input orders: {100 * seeds['mean']:.1f} "
                      f"+- {100 * seeds['std']:.1f} %")
    bad = {k: v for k, v in s["status"].items() if k != "ok"}
    if bad:
        console.print(f"[yellow]pairs without a usable prediction:[/] {bad} (counted as not registered)")
    console.print(f"results: {ev_dir / 'results.csv'}")


@app.command("matchers")
def list_matchers(
    params: Optional[str] = typer.Option(None, "--params", help="show this matcher's parameters (name, type, default)"),
):
    """List the registered matchers (entry-point group i2pbench.matchers)."""
    from .matcher import UnknownMatcherError, matcher_class, registered
    from .params import describe

    if params:
        try:
            cls = matcher_class(params)
        except UnknownMatcherError as exc:
            _fail(str(exc))
        if cls.Params is None:
            console.print(f"{params} declares no parameters (it accepts any --param)")
            return
        table = Table(title=f"--param of {params}")
        for col in ("name", "type", "default", "help"):
            table.add_column(col)
        for row in describe(cls.Params):
            table.add_row(row["name"], row["type"], repr(row["default"]), row["help"])
        console.print(table)
        return

    table = Table(title="registered matchers")
    table.add_column("name")
    table.add_column("description")
    for name in sorted(registered()):
        try:
            desc = matcher_class(name).description
        except Exception as exc:  # a broken third-party plug-in must not hide the others
            desc = f"[red]fails to load: {exc}"
        table.add_row(name, desc)
    console.print(table)


def _run_options(matcher, data, out, param, checkpoint, occlusion, device, shard):
    """Check the options shared by `predict` and `eval` before any prediction is made, and fill
    in what was left out (the one prepared folder, runs/<matcher>-<data>, the zoo's checkpoint),
    saying what was chosen."""
    from .defaults import DefaultError, choose_checkpoint, choose_data, choose_out
    from .zoo import ZooError

    levels = _parse_occlusion(occlusion)
    _check_device(device)
    i, n = _parse_shard(shard)
    try:
        data, said_data = choose_data(data)
        out, said_out = choose_out(out, matcher, data)
        checkpoint, said_ckpt = choose_checkpoint(checkpoint, matcher, data)
    except (DefaultError, ZooError) as exc:
        _fail(str(exc))
    for said in (said_data, said_ckpt, said_out):
        if said:
            console.print(escape(said), soft_wrap=True)
    if out.exists() and not out.is_dir():
        _fail(f"--out {out}: exists and is not a folder")
    return data, out, checkpoint, levels, (i, n), _parse_params(param)


def _predict_levels(matcher, data, out, params, checkpoint, split, levels, device, shard, overwrite, fail_fast):
    """Predict every occlusion level into OUT/occlusion-X.XX; yields each run folder when done."""
    from .matcher import UnknownMatcherError
    from .predict import RunConfigMismatch, predict

    for level in levels:
        run_dir = out / f"occlusion-{level:.2f}"
        try:
            predict(data, matcher, run_dir, params=params, split=split, occlusion=level,
                    checkpoint=str(checkpoint) if checkpoint else None, device=device, overwrite=overwrite,
                    fail_fast=fail_fast, shard=shard)
        except (UnknownMatcherError, RunConfigMismatch, OSError, ValueError) as exc:
            console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
            raise typer.Exit(2) from None
        yield run_dir


_MATCHER_OPT = typer.Option(..., help="registered matcher name (see `i2pbench matchers`)")
_DATA_OPT = typer.Option(None, help="prepared folder (default: the one prepared folder under data/)")
_OUT_OPT = typer.Option(None, help="output folder, one run folder per occlusion level inside "
                        "(default runs/<matcher>-<data>)")
_PARAM_OPT = typer.Option([], "--param", help="matcher parameter key=value (repeatable)")
_CKPT_OPT = typer.Option(None, help="weights for the matcher: a file or a zoo name (`i2pbench models`); "
                         "default: the zoo's model for this matcher and card")
_SPLIT_OPT = typer.Option("test", help="train, val or test")
_OCC_OPT = typer.Option("0", help="comma-separated occlusion ratios, e.g. 0.2,0.4,0.6 (0 is always added)")
_DEVICE_OPT = typer.Option("cpu", help="cpu or cuda")
_SHARD_OPT = typer.Option(None, help="i/n: predict only this share of the pairs (then `i2pbench evaluate --run`)")
_OVERWRITE_OPT = typer.Option(False, help="replace predictions made with another configuration")
_FAIL_FAST_OPT = typer.Option(False, help="stop at the first matcher error instead of recording it")


@app.command("predict")
def predict_cmd(
    matcher: str = _MATCHER_OPT, data: Optional[Path] = _DATA_OPT, out: Optional[Path] = _OUT_OPT,
    param: list[str] = _PARAM_OPT, checkpoint: Optional[str] = _CKPT_OPT, split: str = _SPLIT_OPT, occlusion: str = _OCC_OPT,
    device: str = _DEVICE_OPT, shard: Optional[str] = _SHARD_OPT, overwrite: bool = _OVERWRITE_OPT,
    fail_fast: bool = _FAIL_FAST_OPT,
):
    """Predict only (cached, resumable), for every occlusion level; `i2pbench evaluate --run` scores them."""
    data, out, checkpoint, levels, shard_in, params = _run_options(matcher, data, out, param, checkpoint,
                                                                   occlusion, device, shard)
    for run_dir in _predict_levels(matcher, data, out, params, checkpoint, split, levels, device, shard_in,
                                   overwrite, fail_fast):
        what = f"shard {shard_in[0]}/{shard_in[1]} of " if shard_in[1] > 1 else ""
        console.print(f"predicted {what}{run_dir}; evaluate with `i2pbench evaluate --run {run_dir}`")


@app.command("eval")
def eval_cmd(
    matcher: str = _MATCHER_OPT, data: Optional[Path] = _DATA_OPT, out: Optional[Path] = _OUT_OPT,
    param: list[str] = _PARAM_OPT, checkpoint: Optional[str] = _CKPT_OPT, split: str = _SPLIT_OPT, occlusion: str = _OCC_OPT,
    solver: str = typer.Option("opencv", help="opencv (the reference's P3P RANSAC) or pycolmap (LO-RANSAC)"),
    ransac_seeds: int = typer.Option(1, help="repeat PnP with K shuffled input orders; RR is the mean"),
    device: str = _DEVICE_OPT, shard: Optional[str] = _SHARD_OPT, overwrite: bool = _OVERWRITE_OPT,
    fail_fast: bool = _FAIL_FAST_OPT,
):
    """Predict (cached, resumable) then evaluate, for every occlusion level."""
    _check_run_options(solver, ransac_seeds)   # every option is checked before any prediction is made
    data, out, checkpoint, levels, shard_in, params = _run_options(matcher, data, out, param, checkpoint,
                                                                   occlusion, device, shard)
    for run_dir in _predict_levels(matcher, data, out, params, checkpoint, split, levels, device, shard_in,
                                   overwrite, fail_fast):
        if shard_in[1] > 1:
            console.print(f"shard {shard_in[0]}/{shard_in[1]} of {run_dir} done; run "
                          f"`i2pbench evaluate --run {run_dir}` after all shards")
            continue
        _evaluate_checked(run_dir, solver, ransac_seeds)


@app.command("register")
def register_cmd(
    image: Path = typer.Option(..., help="query image (PNG / JPEG)"),
    cloud: Path = typer.Option(..., help="point cloud (PLY / PCD / XYZ / PTS through open3d, or an (N, 3) .npy), metres"),
    intrinsics: str = typer.Option(..., help="3x3 text file, or fx,fy,cx,cy (pixels of this image)"),
    matcher: str = typer.Option(..., help="registered matcher name (see `i2pbench matchers`)"),
    out: Path = typer.Option(..., help="folder for pose.json, correspondences.png, projection.png"),
    checkpoint: Optional[str] = typer.Option(None, help="weights for the matcher: a file or a zoo name (`i2pbench models`)"),
    param: list[str] = typer.Option([], "--param", help="matcher parameter key=value (repeatable)"),
    depth: Optional[Path] = typer.Option(None, help="16-bit depth PNG of the image (matchers that read depth)"),
    depth_scale: float = typer.Option(1000.0, help="raw depth units per metre (1000 = millimetres)"),
    cloud_scale: float = typer.Option(1.0, help="multiply the cloud by this (0.001 for a cloud in millimetres)"),
    gt_pose: Optional[Path] = typer.Option(None, help="4x4 cam_from_cloud text file: errors and a second picture"),
    solver: str = typer.Option("opencv", help="opencv (P3P RANSAC, the reference) or pycolmap"),
    device: str = typer.Option("cpu", help="cpu or cuda"),
    overwrite: bool = typer.Option(False, help="replace the pose.json and pictures of a previous run in --out"),
):
    """Register one image to one point cloud with any matcher; write the pose and two pictures."""
    from .register import RegisterError, RegisterSettings, register

    _check_run_options(solver, 1)
    _check_device(device)
    _writable_output(out, "folder", overwrite, lambda d: (d / "pose.json").exists())
    if not (depth_scale > 0 and cloud_scale > 0):
        _fail("--depth-scale and --cloud-scale must be positive")
    if checkpoint is not None:
        from .zoo import ZooError, resolve_checkpoint

        try:
            checkpoint = resolve_checkpoint(checkpoint)
        except ZooError as exc:
            _fail(str(exc))
    try:
        res = register(image, cloud, intrinsics, matcher, out, params=_parse_params(param), checkpoint=checkpoint,
                       depth_path=depth, gt_pose_path=gt_pose, device=device,
                       settings=RegisterSettings(solver=solver, depth_scale=depth_scale, cloud_scale=cloud_scale))
    except (RegisterError, OSError, ValueError, LookupError) as exc:
        _fail(str(exc))
    if res["found"]:
        console.print(f"pose found: {res['num_inliers']} inliers of {res['num_correspondences']} correspondences")
    else:
        console.print(f"[yellow]no pose:[/] {res['reason']} ({res['num_correspondences']} correspondences)")
    vs = res.get("against_ground_truth", {})
    if "rre_deg" in vs:
        console.print(f"against the ground truth: RRE {vs['rre_deg']:.2f} deg, RTE {100 * vs['rte_m']:.1f} cm")
    console.print(f"wrote {out / 'pose.json'}, {', '.join(Path(p).name for p in res['pictures'])}")


def _evaluate_checked(run: Path, solver: str, ransac_seeds: int) -> None:
    from .evaluate import evaluate

    if not (run / "run.json").is_file():
        _fail(f"--run {run}: not a run folder (no run.json; `i2pbench eval --out OUT` writes OUT/occlusion-*/)")
    try:
        _print_eval(evaluate(run, solver=solver, ransac_seeds=ransac_seeds))
    except (OSError, ValueError) as exc:
        _fail(str(exc))


@app.command("evaluate")
def evaluate_cmd(
    run: list[Path] = typer.Option(..., help="run folder(s) with predictions (repeatable: e.g. after shards)"),
    solver: str = typer.Option("opencv", help="opencv or pycolmap"),
    ransac_seeds: int = typer.Option(1, help="PnP repeats with shuffled input orders"),
):
    """Evaluate cached predictions without running the matcher (another solver, or runs filled by
    `--shard` predictions: missing predictions count as failures)."""
    _check_run_options(solver, ransac_seeds)
    for r in run:
        _evaluate_checked(r, solver, ransac_seeds)


@app.command("compare")
def compare_cmd(
    a: list[Path] = typer.Option(..., "--a", help="run(s) of method A (eval --out or a run folder); one per seed"),
    b: list[Path] = typer.Option(..., "--b", help="run(s) of method B, evaluated on the same pairs"),
    label_a: str = typer.Option("A", help="name of A in the table"),
    label_b: str = typer.Option("B", help="name of B in the table"),
    boot: int = typer.Option(2000, help="bootstrap replicates"),
    out: Optional[Path] = typer.Option(None, help="also write the result as JSON here"),
    overwrite: bool = typer.Option(False, help="replace an existing --out file"),
    evaluation: Optional[str] = typer.Option(None, help="which evaluation of runs that hold several, by its settings "
                                             "(e.g. ransac_seeds=5 or solver=pycolmap)"),
):
    """Paired per-pair differences B - A (IR, FMR, RR, PIR) with bootstrap 95 % intervals."""
    from .compare import CompareError, compare
    from .files import atomic_write_json

    if boot < 100:
        _fail("--boot must be >= 100")
    if out:
        _writable_output(out, "file", overwrite)
    from .report import ReportError, parse_evaluation

    try:
        res = compare(a, b, boot=boot, labels=(label_a, label_b), evaluation=parse_evaluation(evaluation))
    except (CompareError, ReportError, OSError, KeyError) as exc:
        _fail(str(exc))
    table = Table(title=f"{label_b} - {label_a} on {res['pairs']} pairs "
                        f"(seeds: {res['seeds'][label_a]} / {res['seeds'][label_b]})")
    for col in ("metric", f"{label_a} %", f"{label_b} %", "delta (points)", "95 % CI"):
        table.add_column(col, justify="right" if col != "metric" else "left")
    for name, m in res["metrics"].items():
        lo, hi = m["ci95"]
        table.add_row(name.upper(), f"{100 * m[label_a]:.1f}", f"{100 * m[label_b]:.1f}", f"{100 * m['delta']:+.1f}",
                      f"[{100 * lo:+.1f}, {100 * hi:+.1f}]" + (" *" if lo > 0 or hi < 0 else ""))
    console.print(table)
    console.print("* the interval excludes 0")
    for metric, why in res.get("not_compared", {}).items():
        console.print(f"[yellow]{metric.upper()} not compared:[/] {escape(why)}")
    if res.get("pairs_not_in_every_run"):
        console.print(f"[yellow]{res['pairs_not_in_every_run']} pairs are missing from some run; compared on the rest")
    if out:
        try:
            atomic_write_json(out, res)
        except OSError as exc:
            _fail(f"--out {out}: {exc.strerror or exc}")
        console.print(f"wrote {out}")


@app.command("report")
def report_cmd(
    results: list[str] = typer.Option([], help="result folder (eval --out, run or eval folder), optionally DIR:LABEL; "
                                      "repeatable (default: every evaluated run under runs/, one report per data folder)"),
    out: Path = typer.Option(Path("reports/latest"), help="folder for the .tex tables and .png figures"),
    reported: bool = typer.Option(False, help="add the published reference rows (7scenes, rgbdv2; the Kitchen column on the redkitchen-only cards)"),
    figures: bool = typer.Option(True, help="also draw the figures"),
    delta_against: Optional[str] = typer.Option(None, help="label of the baseline: table_delta.tex gives every other "
                                                "method's IR / RR difference with bootstrap 95 % intervals"),
    boot: int = typer.Option(2000, help="bootstrap replicates of the delta table"),
    overwrite: bool = typer.Option(False, help="replace the tables and figures of a previous report in --out"),
    evaluation: Optional[str] = typer.Option(None, help="which evaluation of runs that hold several, by its settings "
                                             "(e.g. ransac_seeds=5 or solver=pycolmap)"),
):
    """LaTeX tables (Tables 1, 2, 3, 7, 9 layouts) and figures from evaluated runs. Folders given
    the same LABEL are runs of one method (seeds): cells show mean +- std over them."""
    from .compare import CompareError
    from .report import ReportError, parse_evaluation, write_report

    if boot < 100:
        _fail("--boot must be >= 100")
    _writable_output(out, "folder", overwrite, lambda d: any(d.glob("*.tex")) or any(d.glob("*/*.tex")))
    if results:
        groups = {out: [(path, label or None) for path, label in map(_split_label, results)]}
    else:
        groups = _every_evaluated_run(out)
    try:
        written = []
        for dest, parsed in groups.items():
            written += write_report(parsed, dest, reported=reported, figures=figures, delta_against=delta_against,
                                    boot=boot, evaluation=parse_evaluation(evaluation))
    except OSError as exc:
        _fail(f"--out {out}: {exc.strerror or exc}")
    except (ReportError, CompareError) as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(2) from None
    for p in written:
        console.print(f"wrote {p}")


def _every_evaluated_run(out: Path) -> dict[Path, list]:
    """`report` without --results: every evaluated run under runs/, labelled by its folder, one
    report per prepared folder (rows on different data never share a table)."""
    import json

    from .defaults import RUNS_ROOT, evaluated_runs

    runs = evaluated_runs()
    if not runs:
        _fail(f"no evaluated run under {RUNS_ROOT}/ (run `i2pbench eval --matcher NAME` first), or give --results")
    by_data: dict[str, list] = {}
    for run in runs:
        first = next(iter(sorted(run.glob("occlusion-*/run.json"))))
        data = Path(json.loads(first.read_text())["config"]["data"]).name
        by_data.setdefault(data, []).append((run, str(run.relative_to(RUNS_ROOT))))
    console.print(f"reporting {len(runs)} evaluated run(s) under {RUNS_ROOT}/: "
                  + "; ".join(f"{d}: {', '.join(label for _, label in rs)}" for d, rs in by_data.items()), soft_wrap=True)
    if len(by_data) == 1:
        return {out: next(iter(by_data.values()))}
    return {out / d: rs for d, rs in by_data.items()}


@app.command("train")
def train_cmd(
    name: str = typer.Argument(..., help="trainable matcher (teacher, teamatch, fcgf-2d3d, ...)"),
    data: Optional[Path] = typer.Option(None, help="prepared folder (its train split is used; val for validation); "
                                        "default: the one prepared folder under data/"),
    out: Optional[Path] = typer.Option(None, help="run folder: checkpoint.pt, model.pt, train_log.csv, val.csv "
                                       "(default runs/<name>-<data>)"),
    preset: str = typer.Option("cpu", help="model preset (cpu, paper, paper-rgbdv2, ...)"),
    max_steps: int = typer.Option(0, help="stop after this many updates (0 = the preset's epochs)"),
    epochs: int = typer.Option(0, help="override the preset's number of epochs"),
    resume: bool = typer.Option(False, help="continue the run in --out from its last checkpoint"),
    param: list[str] = typer.Option([], "--param", help="model / loss field key=value (repeatable)"),
    batch: int = typer.Option(0, help="samples per update over all processes (0 = preset)"),
    lr: float = typer.Option(0.0, help="learning rate (0 = preset)"),
    seed: int = typer.Option(-1, help="training seed (-1 = preset)"),
    workers: int = typer.Option(1, help="DataLoader processes building samples ahead (0 = inline)"),
    threads: int = typer.Option(0, help="torch threads (0 = default)"),
    checkpoint_every: int = typer.Option(0, help="steps between checkpoints (0 = preset)"),
    val_every: int = typer.Option(0, help="validate every N epochs (0 = preset)"),
    val_pairs: int = typer.Option(-1, help="validation pairs (-1 = preset, 0 = none)"),
    init: Optional[str] = typer.Option(None, help="start from this checkpoint's weights: a file or a zoo name "
                                       "(teamatch default: the zoo's teacher for the card)"),
    scratch: bool = typer.Option(False, help="teamatch: start from random weights instead of the zoo's teacher"),
    mix: list[str] = typer.Option([], "--mix", help="FOLDER[:WEIGHT]: another prepared folder whose train pairs are "
                                  "drawn with --data's (weight 1; repeatable; default weight 1)"),
    ablation: Optional[str] = typer.Option(None, help="named ablation, e.g. losses=corr+pose, split=random, modes=image"),
    precision: str = typer.Option("fp32", help="forward arithmetic: fp32 (reference) or bf16 (autocast, float32 weights); "
                                  "a resumed run keeps its own"),
    time_budget: float = typer.Option(0.0, help="minutes of wall clock for this invocation, then checkpoint and stop "
                                      "(continue with --resume); 0 = no limit"),
    snapshot_every: int = typer.Option(0, help="also export OUT/snapshots/model-stepNNNNNN.pt every N steps (0 = none)"),
    warmup_steps: int = typer.Option(0, help="linear learning-rate warm-up over the first N steps (0 = none, the "
                                     "reference; a resumed run keeps its own)"),
    grad_clip: float = typer.Option(0.0, help="scale each update's gradient down to this global L2 norm (0 = none, "
                                    "the reference; the log's grad_norm is before clipping; a resumed run keeps its own)"),
):
    """Train a matcher; under `torchrun` the same command runs DistributedDataParallel."""
    from .training import Trainer, TrainSettings, trainer_task

    for opt_name, value in (("--max-steps", max_steps), ("--epochs", epochs), ("--batch", batch),
                            ("--checkpoint-every", checkpoint_every), ("--val-every", val_every),
                            ("--snapshot-every", snapshot_every), ("--warmup-steps", warmup_steps)):
        if value < 0:
            _fail(f"{opt_name} must be >= 0, got {value}")
    from .defaults import DefaultError, choose_data, choose_out, init_for_training
    from .zoo import ZooError

    try:
        data, said_data = choose_data(data)
        out, said_out = choose_out(out, name, data)
        init, said_init = init_for_training(name, init, data, scratch)
    except (DefaultError, ZooError) as exc:
        _fail(str(exc))
    if scratch and init is not None:
        _fail("--scratch and --init contradict each other")
    if int(__import__("os").environ.get("RANK", "0")) == 0:
        for said in (said_data, said_init, said_out):
            if said:
                console.print(escape(said), soft_wrap=True)
    try:
        task_cls = trainer_task(name)
        params = _parse_params(param)
        if init:
            params["init"] = str(init)
        if ablation:
            params["ablation"] = ablation
        if mix:
            params["mix"] = list(mix)
        task = task_cls(data, preset, params)
    except (LookupError, ValueError, FileNotFoundError) as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(2) from None
    s = task_cls.default_settings(preset)
    for key, value, unset in (("max_steps", max_steps, 0), ("epochs", epochs, 0), ("batch", batch, 0), ("lr", lr, 0.0),
                              ("seed", seed, -1), ("checkpoint_every", checkpoint_every, 0),
                              ("val_every_epochs", val_every, 0), ("val_pairs", val_pairs, -1)):
        if value != unset:
            s[key] = value
    if not (time_budget >= 0 and time_budget < float("inf")):
        _fail(f"--time-budget must be a number of minutes >= 0, got {time_budget}")
    s |= {"workers": workers, "threads": threads, "precision": precision, "time_budget_s": 60.0 * time_budget,
          "snapshot_every": snapshot_every, "warmup_steps": warmup_steps, "grad_clip": grad_clip}
    try:
        summary = Trainer(task, out, TrainSettings(**s)).run(resume=resume)
    except (OSError, ValueError) as exc:  # FileExistsError: a run without --resume
        console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(2) from None
    if int(__import__("os").environ.get("RANK", "0")) == 0:
        console.print(summary)
    if "stopped_by_signal" in summary:   # saved, but not finished: a wrapper script must not go on
        import signal

        name = summary["stopped_by_signal"]
        console.print(f"stopped by {name} at step {summary['end_step']} (checkpoint and model.pt written); "
                      "continue with the same command and --resume")
        raise typer.Exit(128 + int(signal.Signals[name]))


@app.command("models")
def models_cmd(
    check: bool = typer.Option(False, help="also verify every file's sha256"),
):
    """The model zoo (checkpoints/zoo.toml): shipped checkpoints by name, the cards they are the
    default for, and their headline metrics. Use a name with --checkpoint."""
    from .zoo import ZooError, load_zoo, zoo_path

    try:
        zoo = load_zoo()
    except ZooError as exc:
        _fail(str(exc))
    if not zoo:
        _fail(f"no zoo manifest at {zoo_path()}")
    # one RR column per card any model has been evaluated on, in the order the manifest first names them
    cards = list(dict.fromkeys(card for e in zoo.values() for card, m in e.metrics.items() if "rr" in m))
    table = Table(title=f"model zoo ({zoo_path()}); RR % on each card, -- where not evaluated")
    table.add_column("name", no_wrap=True)
    for col in ("trained on", "steps", "CPU h", *cards):
        table.add_column(col, justify="left" if col == "trained on" else "right")
    defaults: dict[str, list[str]] = {}
    for e in zoo.values():
        if check:
            try:
                e.verified_path()
            except ZooError as exc:
                _fail(str(exc))
        rr = [f"{e.metrics[c]['rr']:.1f}" if "rr" in e.metrics.get(c, {}) else "--" for c in cards]
        table.add_row(e.name, e.trained_on, f"{e.steps:,}", f"{e.cpu_hours:.2f}", *rr)
        for card in e.default_for:
            defaults.setdefault(card, []).append(f"{e.matcher} -> {e.name}")
    console.print(table)
    for card, items in defaults.items():
        console.print(f"default on {card}: " + ", ".join(items), soft_wrap=True)
    if check:
        console.print(f"all {len(zoo)} files present with their recorded sha256")


@zoo_app.command("ship")
def zoo_ship_cmd(
    run: Path = typer.Argument(..., help="a finished training run folder (model.pt, run.json, train_log.csv)"),
    name: str = typer.Option(..., help="the zoo name, starting with the matcher's (file: checkpoints/NAME.pt)"),
    experiment: Optional[str] = typer.Option(None, help="FILE#ARM that trains it again (default: inferred from "
                                             "runs/<experiment>/<arm>-s<seed>)"),
    note: Optional[str] = typer.Option(None, help="one line on what the model is (kept from the old entry with --replace)"),
    default_for: list[str] = typer.Option([], help="a card on which it becomes the matcher's default (repeatable)"),
    init_from: Optional[str] = typer.Option(None, help="the zoo model the run started from, when its recorded "
                                            "--init path is not a zoo file or run folder"),
    replace: bool = typer.Option(False, help="rewrite the entry of that name (its metrics are dropped: re-evaluate)"),
    unfinished: bool = typer.Option(False, help="ship a run that stopped before its planned steps"),
):
    """Ship a training run as a zoo model: float16 file, sha256, steps and CPU hours of the whole
    --init chain, the training logs, the [[model]] entry. Then evaluate it and `i2pbench zoo metrics`."""
    from .zoo import ZooError, zoo_path
    from .zoo_ship import ship_run

    try:
        e = ship_run(run, name, zoo_path(), experiment=experiment, note=note, replace=replace,
                     unfinished=unfinished, default_for=list(default_for) or None, init_from=init_from)
    except (ZooError, OSError, ValueError) as exc:
        _fail(str(exc))
    console.print(f"shipped {run} as {e['name']} ({e['file']}, sha256 {e['sha256'][:12]}..., {e['steps']:,} steps, "
                  f"{e['cpu_hours']:.2f} CPU h" + (f"; started from {e['chain']}" if e["chain"] else "") + ")",
                  soft_wrap=True)
    cards = e["dropped_metrics"] or ["CARD"]
    console.print("next: add the row to results/<card>/page.toml, then "
                  + "; ".join(f"i2pbench results eval {c} --row {name}" for c in cards)
                  + f"; i2pbench zoo metrics {name} " + " ".join(f"--card {c}" for c in cards)
                  + "; i2pbench results build", soft_wrap=True)


@zoo_app.command("metrics")
def zoo_metrics_cmd(
    name: str = typer.Argument(..., help="a zoo model"),
    card: list[str] = typer.Option(..., help="a results/<card>/ page that has evaluated it (repeatable)"),
    root: Path = typer.Option(Path("results"), help="results folder"),
):
    """Copy a zoo model's headline IR / FMR / RR / PIR on CARD (occlusion 0, from results/CARD/NAME/)
    into its entry, after checking that the evaluation used this file."""
    from .zoo import ZooError, zoo_path
    from .zoo_ship import set_metrics

    try:
        metrics = set_metrics(name, list(card), zoo_path(), root)
    except (ZooError, OSError) as exc:
        _fail(str(exc))
    for c in card:
        m = metrics[c]
        console.print(f"{name} on {c}: " + " / ".join(f"{k.upper()} {m[k]:.1f}" for k in ("ir", "fmr", "rr", "pir")
                                                    if k in m), soft_wrap=True)


@experiment_app.command("run")
def experiment_run_cmd(
    file: Path = typer.Argument(..., help="experiments/*.toml"),
    time_budget: float = typer.Option(0.0, help="minutes of training for this invocation (0 = no limit); "
                                      "run the same command again to continue"),
    parallel: int = typer.Option(1, help="arms trained at once (give each threads = 1 on 2 cores)"),
    dry_run: bool = typer.Option(False, help="print the commands and run nothing"),
    arm: list[str] = typer.Option([], help="only this arm: trained, evaluated and reported alone (repeatable)"),
    train_only: bool = typer.Option(False, help="train (resumable) and stop before the evaluation and report"),
):
    """Train every arm and seed of an experiment (resumable), evaluate, and report (runs/<name>/).
    A SIGTERM or Ctrl-C stops every training at the end of its step (saved); the same command continues."""
    import subprocess

    from .experiment import ExperimentError, load_experiment, run_experiment, select_arms

    if parallel < 1 or not (0 <= time_budget < float("inf")):
        _fail("--parallel must be >= 1 and --time-budget a number of minutes >= 0")
    try:
        exp = select_arms(load_experiment(file), arm)
        finished = run_experiment(exp, time_budget, parallel, dry_run, echo=lambda t: console.print(escape(t), soft_wrap=True),
                                  train_only=train_only)
    except ExperimentError as exc:
        _fail(str(exc))
    except subprocess.CalledProcessError as exc:
        _fail(f"step failed (exit {exc.returncode}): {' '.join(map(str, exc.cmd))}")
    if not finished:
        raise typer.Exit(3)


@experiment_app.command("ship")
def experiment_ship_cmd(
    file: Path = typer.Argument(..., help="experiments/*.toml"),
    arm: list[str] = typer.Option([], help="only this arm (repeatable)"),
    replace: bool = typer.Option(False, help="rewrite zoo entries of those names (their metrics are dropped)"),
):
    """Ship each finished arm's model into the zoo under the name its `ship` key gives (`i2pbench
    zoo ship`); arms not finished here, or listed already, are said and left. Exit 3 if any is left."""
    from .experiment import ExperimentError, load_experiment, select_arms
    from .zoo import ZooError, zoo_path
    from .zoo_ship import ship_arms

    try:
        exp = select_arms(load_experiment(file), arm)
        if not any(a.ship for a in exp.arms):
            _fail(f"{file}: no arm names a `ship` model")
        shipped, left = ship_arms(exp, zoo_path(), replace, echo=lambda t: console.print(escape(t), soft_wrap=True))
    except (ExperimentError, ZooError, OSError) as exc:
        _fail(str(exc))
    if shipped:
        console.print("next, for each: add its row to results/<card>/page.toml, `i2pbench results eval <card> --row NAME`, "
                      "`i2pbench zoo metrics NAME --card <card>`, `i2pbench results build`", soft_wrap=True)
    if left:
        raise typer.Exit(3)


@experiment_app.command("status")
def experiment_status_cmd(
    file: Path = typer.Argument(..., help="experiments/*.toml"),
    arm: list[str] = typer.Option([], help="only this arm (repeatable)"),
):
    """Where each arm and seed stands: steps logged of its budget, CPU hours spent, recent seconds
    per step and the CPU hours left at that rate, resume state saved in checkpoints/in-progress/,
    zoo model, evaluations. Reads files only."""
    from .experiment import ExperimentError, load_experiment, select_arms
    from .experiment_status import RECENT_STEPS, run_status
    from .zoo import ZooError, load_zoo

    try:
        exp = select_arms(load_experiment(file), arm)
        rows = run_status(exp, load_zoo())
    except (ExperimentError, ZooError, OSError) as exc:
        _fail(str(exc))
    table = Table(title=f"{exp.name} ({file}): runs in {exp.root}/")
    for col in ("arm", "state", "steps", "CPU h", f"s / step (last {RECENT_STEPS})", "CPU h left", "saved",
                "zoo model", "evaluated on"):
        table.add_column(col, justify="right" if col in ("steps", "CPU h", "CPU h left", "saved") or
                         col.startswith("s / step") else "left")
    for r in rows:
        no_log = r.logged_steps == 0 and r.state == "shipped"   # shipped from another machine's run
        table.add_row(f"{r.arm}-s{r.seed}", r.state, f"{'--' if no_log else f'{r.logged_steps:,}'} / {r.max_steps:,}",
                      "--" if no_log else f"{r.cpu_hours:.2f}",
                      "--" if r.s_per_step is None else f"{r.s_per_step:.2f}",
                      "--" if r.remaining_h is None else f"{r.remaining_h:.2f}",
                      f"{r.saved_step:,}" if r.saved_step else "--",
                      (r.zoo_name + ("" if r.shipped else " (not yet)")) if r.zoo_name else "--",
                      ", ".join(r.evaluated) or "--")
    console.print(table)
    left = [r.remaining_h for r in rows if r.state in ("training", "not started")]
    if left:
        known = [h for h in left if h is not None]
        console.print(f"{len(left)} run(s) to train: {sum(known):.1f} CPU h left at their recent rates"
                      + (f", {len(left) - len(known)} not started (no rate yet)" if len(known) < len(left) else ""),
                      soft_wrap=True)


@experiment_app.command("list")
def experiment_list_cmd(folder: Path = typer.Option(Path("experiments"), help="folder of experiment files")):
    """The experiment files and their arms."""
    from .experiment import ExperimentError, load_experiment

    table = Table(title=f"experiments in {folder}/")
    for col in ("file", "arms (trainer, steps, seeds)", "description"):
        table.add_column(col)
    for path in sorted(folder.glob("*.toml")):
        try:
            exp = load_experiment(path)
        except ExperimentError as exc:
            table.add_row(path.name, f"[red]{escape(str(exc))}", "")
            continue
        arms = "; ".join(f"{a.name} ({a.trainer}, {a.max_steps}, {','.join(map(str, a.seeds))})" for a in exp.arms)
        table.add_row(path.name, arms, exp.description)
    console.print(table)


@results_app.command("add")
def results_add_cmd(
    run: Path = typer.Option(..., help="an evaluated `i2pbench eval --out` folder"),
    name: str = typer.Option(..., help="the row's name (a zoo model's name for a zoo checkpoint)"),
    root: Path = typer.Option(Path("results"), help="results folder (rows go to ROOT/<card>/<name>/)"),
    evaluation: Optional[str] = typer.Option(None, help="which evaluation of runs that hold several (e.g. ransac_seeds=5)"),
    overwrite: bool = typer.Option(False, help="replace a row of that name"),
):
    """Copy a run's evaluation (run.json, eval.json, summary.json, results.csv; no predictions) into results/."""
    from .report import ReportError, parse_evaluation
    from .results import add_results

    try:
        for p in add_results(run, name, root, parse_evaluation(evaluation), overwrite):
            console.print(f"wrote {p}")
    except (ReportError, OSError) as exc:
        _fail(str(exc))


@results_app.command("eval")
def results_eval_cmd(
    card: str = typer.Argument(..., help="a results/<card>/ folder whose page.toml names the rows, data and occlusion"),
    row: list[str] = typer.Option([], "--row", help="evaluate only this row, even if it has results (repeatable)"),
    root: Path = typer.Option(Path("results"), help="results folder"),
    runs: Path = typer.Option(Path("runs/zoo"), help="run folders go to RUNS/<card>/<row>/ (predictions cached)"),
    overwrite: bool = typer.Option(False, help="re-evaluate rows that already have results"),
):
    """Evaluate a page's zoo models on its benchmark (each row: its zoo matcher, the page's data and
    occlusion levels) and add their results; rows that have results are kept unless named or --overwrite."""
    from .report import ReportError
    from .results import evaluate_page

    card_dir = root / card
    if Path(card).name != card or not card_dir.is_dir():
        _fail(f"{card_dir}: no such results folder")
    try:
        done = evaluate_page(card_dir, runs, list(row) or None, overwrite,
                             say=lambda m: console.print(escape(m), soft_wrap=True))
    except (ReportError, OSError) as exc:
        _fail(str(exc))
    console.print(f"evaluated {len(done)} row(s) of {card_dir}" + (f": {', '.join(done)}" if done else
                  " (every row has results; --row NAME or --overwrite to redo)")
                  + "; `i2pbench results build` regenerates the pages")


@results_app.command("build")
def results_build_cmd(
    root: Path = typer.Option(Path("results"), help="committed results (ROOT/<card>/<row>/occlusion-*/)"),
    out: Path = typer.Option(Path("reports"), help="pages go to OUT/<card>/README.md with their tables and figures"),
    figures: bool = typer.Option(True, help="also draw the figures"),
    readme: Optional[Path] = typer.Option(Path("README.md"), help="README whose results block is rewritten "
                                          "from the pages' headline rows"),
):
    """Regenerate every benchmark page (reports/<card>/) and the README's results table from the committed results."""
    from .compare import CompareError
    from .report import ReportError
    from .results import build_pages

    try:
        written = build_pages(root, out, figures, readme if readme and readme.is_file() else None)
    except (ReportError, CompareError, OSError) as exc:
        _fail(str(exc))
    console.print(f"wrote {len(written)} files under {out}/: "
                  + ", ".join(sorted({str(p.parent) for p in written})))


@app.command("curve")
def curve_cmd(
    run: Path = typer.Argument(..., help="a training run folder (snapshots/model-step*.pt from --snapshot-every, model.pt)"),
    data: Path = typer.Option(..., help="prepared folder to evaluate every snapshot on"),
    out: Optional[Path] = typer.Option(None, help="output folder (default RUN/curve/<data folder name>)"),
    matcher: Optional[str] = typer.Option(None, help="the matcher that loads the snapshots (default: the run's trainer)"),
    split: str = _SPLIT_OPT,
    occlusion: float = typer.Option(0.0, help="one occlusion ratio"),
    ransac_seeds: int = typer.Option(1, help="PnP repeats with shuffled input orders; RR is the mean"),
    target_rr: Optional[float] = typer.Option(None, help="also say the first step (and its CPU hours) with RR >= this %"),
):
    """Registration-level learning curve: every snapshot of a training run evaluated on a benchmark
    (predictions cached), against the CPU hours it cost; OUT/curve.csv and OUT/curve.png."""
    from .curve import first_reaching, run_curve

    _check_run_options("opencv", ransac_seeds)
    if not 0 <= occlusion < 1:
        _fail(f"--occlusion must be in [0, 1), got {occlusion}")
    out = out or run / "curve" / data.name
    try:
        rows = run_curve(run, data, out, matcher, split, occlusion, ransac_seeds=ransac_seeds,
                         say=lambda m: console.print(escape(m), soft_wrap=True))
    except (OSError, ValueError, LookupError) as exc:
        _fail(str(exc))
    console.print(f"wrote {out / 'curve.csv'} and {out / 'curve.png'} ({len(rows)} steps)")
    if target_rr is not None:
        hit = first_reaching(rows, "rr", target_rr)
        hours = lambda r: r["cpu_hours"] if r["cpu_hours"] != "" else r["own_cpu_hours"]  # noqa: E731
        console.print(f"RR >= {target_rr:g} % first at step {hit['step']:,} ({hours(hit):.2f} CPU h)" if hit else
                      f"RR >= {target_rr:g} % at no evaluated step (best {max(r['rr'] for r in rows):.1f} % "
                      f"at step {max(rows, key=lambda r: r['rr'])['step']:,})", soft_wrap=True)


@app.command("plot-training")
def plot_training_cmd(
    run: list[str] = typer.Option(..., help="training run folder, optionally DIR:LABEL; repeatable"),
    out: Path = typer.Option(..., help="PNG to write"),
    smooth: int = typer.Option(25, help="running-mean window over steps"),
    max_step: int = typer.Option(0, help="show steps up to this one only (0 = all)"),
):
    """Learning curves (loss terms, fine recall, validation IR / FMR / RR / PIR) of training runs."""
    from .report_figures import learning_curves

    runs = []
    for path, label in map(_split_label, run):
        if not (path / "train_log.csv").is_file():
            console.print(f"[red]error:[/] {path}: no train_log.csv")
            raise typer.Exit(2)
        runs.append((path, label or path.name))
    console.print(f"wrote {learning_curves(runs, out, smooth, max_step)}")


@bench_app.command("harness")
def bench_harness_cmd(
    data: Optional[Path] = typer.Option(None, help="prepared folder (e.g. the 7scenes-mini one): oracle input"),
    run: Optional[Path] = typer.Option(None, help="a run folder with a learned matcher's cached predictions "
                                       "(e.g. runs/teacher-mini/occlusion-0.00): evaluate's own step, PIR included"),
    outlier_ratio: float = typer.Option(0.5, help="oracle outlier ratio"),
    repeats: int = typer.Option(3, help="passes over the pairs; medians are reported"),
    threads: int = typer.Option(2, help="torch/OpenCV threads"),
):
    """Harness time per pair beside the matcher: load + ground truth + PnP + metrics, on oracle
    input (--data) or on a run's predictions (--run, with PIR)."""
    from .bench import bench_evaluation, bench_harness

    if (data is None) == (run is None):
        _fail("give one of --data (oracle input) or --run (a run folder's predictions)")
    if repeats < 1:
        _fail("--repeats must be >= 1")
    try:
        if run is not None:
            bench_evaluation(run, repeats, threads, console)
        else:
            bench_harness(data, outlier_ratio, repeats, threads, console)
    except (OSError, ValueError) as exc:
        _fail(str(exc))


@bench_app.command("shards")
def bench_shards_cmd(
    matcher: str = typer.Option(..., help="registered matcher name"),
    data: Path = typer.Option(..., help="prepared folder (e.g. data/synthetic-scale: 2,282 test pairs)"),
    out: Path = typer.Option(..., help="new folder for the two runs, their logs and bench-shards.json"),
    checkpoint: Optional[str] = typer.Option(None, help="the matcher's weights: a file or a zoo name"),
    param: list[str] = typer.Option([], help="matcher parameter key=value (repeatable)"),
    shards: int = typer.Option(2, help="shard processes started at once"),
    threads: int = typer.Option(1, help="OMP_NUM_THREADS of every process"),
    split: str = typer.Option("test", help="train, val or test"),
):
    """Predictions by one process, then by SHARDS processes at once (`predict --shard i/N`), each
    scored by `evaluate`: wall time, pairs/s, peak memory, speed-up, and the per-pair results
    checked equal."""
    from .bench_shards import BenchError, bench_shards

    try:
        bench_shards(matcher, data, out, shards, threads, checkpoint, param, split, console)
    except BenchError as exc:
        _fail(str(exc))


@bench_app.command("matchers")
def bench_matchers_cmd(
    data: Path = typer.Option(..., help="prepared folder (e.g. data/7scenes-mini)"),
    model: list[str] = typer.Option(..., help="a zoo model name, or MATCHER:CHECKPOINT (repeatable)"),
    pairs: int = typer.Option(10, help="pairs, spread evenly over the split"),
    threads: int = typer.Option(1, help="torch threads"),
    split: str = typer.Option("test", help="train, val or test"),
    out: Optional[Path] = typer.Option(None, help="also write the figures to this JSON file"),
):
    """Matcher time per pair of several models on the same pairs, model after model within each
    pair (one process, one warm-up match each): the comparison Table 9's separate evaluations
    cannot give."""
    from .bench_matchers import BenchMatchersError, bench_matchers

    try:
        bench_matchers(data, model, pairs, threads, console, split, out)
    except BenchMatchersError as exc:
        _fail(str(exc))


@bench_app.command("train")
def bench_train_cmd(
    data: Path = typer.Option(..., help="prepared folder whose train pairs are sampled (e.g. data/7scenes-mini)"),
    trainer: list[str] = typer.Option(..., help="a trainable matcher (teacher, teamatch, fcgf-2d3d, ...; repeatable)"),
    steps: int = typer.Option(10, help="timed steps per trainer (after one warm-up step)"),
    preset: str = typer.Option("cpu", help="model preset of every trainer"),
    param: list[str] = typer.Option([], "--param", help="model / loss / sample field key=value for every trainer"),
    threads: int = typer.Option(1, help="torch threads"),
    precision: str = typer.Option("fp32", help="forward arithmetic: fp32 or bf16 (as `i2pbench train --precision`)"),
    out: Optional[Path] = typer.Option(None, help="also write the figures to this JSON file"),
):
    """Training-step time of several trainers on the same train pairs, trainer after trainer within
    each step (sample, forward, loss, backward + update; random weights): what a train log's
    time_s cannot separate from the other work on the cores."""
    from .bench_train import BenchTrainError, bench_train

    try:
        bench_train(data, trainer, steps, threads, console, preset, _parse_params(param), out, precision)
    except (BenchTrainError, ValueError) as exc:
        _fail(str(exc))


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
    protocol: str = typer.Option("synthetic", help="card whose [synthetic] look to render (synthetic-train: fine detail)"),
):
    """Synthetic rendering speed (frames/s, median of repeats)."""
    from .bench import bench_synthetic as run

    run(frames, repeats, workers, console, protocol)


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
