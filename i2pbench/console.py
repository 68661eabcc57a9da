"""The one progress bar of the command-line steps (rich), so every step looks and resumes alike."""

from __future__ import annotations

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


def progress_bar(show: bool = True, info: bool = False) -> Progress:
    """A rich progress bar: label, bar, done/total, elapsed time (and ``task.fields['info']`` when
    ``info``, for per-step text such as a training loss). ``show = False`` gives a silent one."""
    columns = [TextColumn("{task.description:<22}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    if info:
        columns.append(TextColumn("{task.fields[info]}"))
    return Progress(*columns, disable=not show)
