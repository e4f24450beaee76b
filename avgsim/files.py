"""Output files written whole or not at all, and the TOML values they are written with.

Every artefact of a run (tables, plots, summaries, frames) is written to a temporary name
beside its destination and renamed over it when complete, so that an interrupted run never
leaves a truncated file: a reader sees the previous version or the new one.
"""

import contextlib
import numbers
import os
from pathlib import Path

__all__ = ["atomic_path", "save_figure", "toml_document", "toml_value", "write_text"]


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block
    completes, remove it when the block raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path, text):
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def save_figure(fig, path, **kwargs):
    """``fig.savefig`` to ``path`` atomically, the format from ``path``'s suffix."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kwargs)


# What a TOML basic string must escape: the quote, the backslash and the control characters.
_TOML_ESCAPES = {chr(c): f"\\u{c:04x}" for c in (*range(0x20), 0x7F)} | {'"': '\\"', "\\": "\\\\"}


def toml_value(v):
    """``v`` (a bool, integer, float, string, or a list of these) as a TOML value; the one
    writer of the configuration and ILOAD files, which tomllib reads back to ``v``.

    Examples
    --------
    >>> toml_value([1, 2.5, "a\\"b", True])
    '[1, 2.5, "a\\\\"b", true]'
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        return repr(float(v))  # nan and inf are TOML too
    if isinstance(v, str):
        return '"' + "".join(_TOML_ESCAPES.get(ch, ch) for ch in v) + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"toml_value(): no TOML form for {type(v).__name__}")


def toml_document(d, prefix=""):
    """A nested dict of TOML values as a TOML document: plain keys first, then each dict
    value as a ``[table]`` (``[a.b]`` below it), which tomllib reads back to ``d``."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{prefix}{_toml_key(k)}"
        out += f"\n\n[{name}]\n" + toml_document(v, prefix=name + ".")
    return out.strip() + "\n"


def _toml_key(k):
    """``k`` as a bare TOML key when it is one, else quoted."""
    k = str(k)
    bare = k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k)
    return k if bare else toml_value(k)
