"""Writers of the jobs' outputs: every file is written to a temporary name and renamed.

No math here: these functions format and store what the libraries computed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vo.artifacts import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from anfis_torch.model import ANFIS


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None]) -> Path:
    """Call `write(tmp_path)` and rename the result onto `path`, so no half file is ever seen.

    Args:
        path: the destination; its folder is created.
        write: writes the whole file to the temporary path it is given.

    Returns:
        The destination path.
    """
    with atomic_path(path, make_parents=True) as tmp:
        write(str(tmp))
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write a text file atomically (UTF-8)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def save_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> Path:
    """Write `data` as indented JSON atomically; NaN/inf become null (strict JSON)."""
    return write_text(path, json.dumps(_plain(data), indent=2, allow_nan=False) + "\n")


def load_result(path: str | os.PathLike[str], config_hash: str) -> dict[str, Any] | None:
    """The JSON result at `path` when its ``config_hash`` is `config_hash`, else None.

    None also for a missing or unreadable file: a job whose result this returns is done, and
    any other is run (again).
    """
    try:
        result = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return result if result.get("config_hash") == config_hash else None


def write_csv(
    path: str | os.PathLike[str],
    columns: Mapping[str, Sequence[Any] | np.ndarray],
    *,
    float_format: str = "{:.9g}",
) -> Path:
    """Write equal-length columns as a CSV file with a header row, atomically.

    Args:
        path: destination.
        columns: column name -> values (all the same length).
        float_format: format of float values.

    Raises:
        ValueError: when the columns differ in length.
    """
    lengths = {name: len(values) for name, values in columns.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"columns: lengths differ: {lengths}")

    def fmt(v: Any) -> str:
        if isinstance(v, float | np.floating):
            return float_format.format(float(v))
        return str(v)

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(list(columns))
    writer.writerows(zip(*([fmt(v) for v in values] for values in columns.values()), strict=True))
    return write_text(path, buffer.getvalue())


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and release it."""
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    finally:
        fig.clear()


def consequent_listing(model: ANFIS) -> str:
    """The rule consequents as the paper's Appendix A lists them, one output MF a line.

    `out1mf<k> = [a_1 ... a_n c]`: the coefficients of z = a_1 x_1 + ... + a_n x_n + c in the
    order of the inputs (MATLAB's `.fis` order), full precision; constant output MFs list [c].
    """
    spec = model.to_spec()
    names = [var.name for var in spec.inputs]
    out = spec.outputs[0]
    lines = [
        f"% {spec.name}: consequents of the {len(spec.rules)} rules of output {out.name!r}",
        f"% linear: z = {' + '.join(f'a{i + 1}*{n}' for i, n in enumerate(names))} + c",
        "% listed as [a1 ... an c] (constant output MFs: [c])",
    ]
    for mf in out.mfs:
        lines.append(f"{mf.name} = [{' '.join(repr(float(p)) for p in mf.params)}]")
    return "\n".join(lines) + "\n"


def format_table(
    rows: Iterable[Sequence[Any]], header: Sequence[str], *, float_format: str = "{:.4f}"
) -> str:
    """A plain aligned text table (for the console and the log)."""

    def cell(v: Any) -> str:
        if isinstance(v, float | np.floating):
            return "-" if not math.isfinite(float(v)) else float_format.format(float(v))
        return str(v)

    body = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(header)]
    line = "  ".join(
        h.ljust(w) if i == 0 else h.rjust(w)
        for i, (h, w) in enumerate(zip(header, widths, strict=True))
    )
    rule = "  ".join("-" * w for w in widths)
    out = [line, rule]
    for r in body:
        out.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    return "\n".join(out)
