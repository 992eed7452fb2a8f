"""Split files of video datasets (STEPS's and RNW's format), the frame tuples they give, the
split files shipped with the package, and the checks shared by the readers built on them (the
one-line report of files a split names but lacks, item indices).

Format, one frame a line: the first whitespace-separated token is the frame (a RobotCar
timestamp, ``1418755539083324 1`` or just ``1418757162925551``; a nuScenes scene name or
token); blank lines and lines starting with ``#`` are skipped (RNW comments out static frames
so); a line starting with ``-----`` ends a chunk of consecutive frames. Frame tuples never
cross a chunk boundary.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

from ldc_jax.data.image_io import DataError, read_list_lines

SPLIT_DIR = Path(__file__).resolve().parent / "split_files"
MAX_LISTED = 20
CHUNK_END = "-----"

T = TypeVar("T")


def read_lines(path: str | Path) -> list[tuple[int, list[str]]]:
    """(line number, tokens) of each line of a list file that is not blank and does not start
    with ``#`` (after stripping). ``DataError`` naming the file when it is missing, unreadable
    or has no such line."""
    out = [(lineno, line.split()) for lineno, line in read_list_lines(path)]
    if not out:
        raise DataError(f"{path}: list file is empty")
    return out


def read_numbered_chunks(path: str | Path) -> list[list[tuple[int, str]]]:
    """``read_chunks`` with each frame's line number: chunks of (line number, frame)."""
    chunks: list[list[tuple[int, str]]] = []
    chunk: list[tuple[int, str]] = []
    for lineno, tokens in read_lines(path):
        if tokens[0].startswith(CHUNK_END):
            # as STEPS: every separator closes a chunk, an empty one included
            chunks.append(chunk)
            chunk = []
        else:
            chunk.append((lineno, tokens[0]))
    if chunk:
        chunks.append(chunk)
    if not any(chunks):
        raise DataError(f"{path}: split file names no frames")
    return chunks


def read_chunks(path: str | Path) -> list[list[str]]:
    """The chunks of consecutive frames of a split file (STEPS's ``read_chunks``): the first
    token of each line, a new chunk after each ``-----`` line. ``DataError`` naming the file when
    it is missing, unreadable or names no frame."""
    return [[frame for _, frame in chunk] for chunk in read_numbered_chunks(path)]


def sequence_items(chunks: Sequence[Sequence[T]], frame_ids: Sequence[int] = (0, -1, 1)
                   ) -> list[tuple[T, ...]]:
    """Frame tuples as STEPS's ``make_sequence``: for each chunk at least ``len(frame_ids)``
    long and each ``i`` in ``range(abs(min(frame_ids)), len(chunk) - abs(max(frame_ids)))``, the
    tuple ``(chunk[i + f] for f in frame_ids)``. ``frame_ids=(0,)`` gives single frames."""
    ids = tuple(int(f) for f in frame_ids)
    if not ids:
        raise ValueError("frame_ids is empty")
    lo, hi = abs(min(ids)), abs(max(ids))
    items = []
    for chunk in chunks:
        if len(chunk) < len(ids):
            continue
        for i in range(lo, len(chunk) - hi):
            items.append(tuple(chunk[i + f] for f in ids))
    return items


def packaged_split(dataset: str, *parts: str) -> Path:
    """The split file ``split_files/<dataset>/<parts...>`` shipped with the package (STEPS's),
    e.g. ``packaged_split("robotcar", "2014-12-16-18-44-24", "train_split.txt")``;
    ``DataError`` when there is none."""
    path = SPLIT_DIR.joinpath(dataset, *parts)
    if not path.is_file():
        raise DataError(f"{path}: no such packaged split file")
    return path


def missing_error(source: str | Path, what: str, entries: Sequence[str], total: int
                  ) -> DataError:
    """One-line ``DataError``: ``source``, how many of ``total`` entries lack ``what``, and the
    first ``MAX_LISTED`` of ``entries`` (e.g. ``line 3: <path>``)."""
    shown = "; ".join(entries[:MAX_LISTED])
    more = f"; ... and {len(entries) - MAX_LISTED} more" if len(entries) > MAX_LISTED else ""
    return DataError(f"{source}: {len(entries)} of {total} entries name a missing {what}: "
                     f"{shown}{more}")
