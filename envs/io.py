"""Small file helpers shared by every package: atomic writes, checksums, finite weights."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` then move the result onto ``path`` in one step.

    A crash mid-write leaves the old file (if any) untouched, never a torn one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o644)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, 0o644)  # mkstemp makes 0600 files; results are meant to be shared
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    def write(tmp: Path) -> None:
        tmp.write_text(text)

    return atomic_write(path, write)


def atomic_write_json(path: str | Path, data: Any) -> Path:
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def write_generated(files: Mapping[Path, str], check: bool, command: str) -> int:
    """Bring generated text files up to date: write (atomically) each of ``files`` whose
    text differs, or with ``check`` change nothing and name the stale ones with the
    ``command`` that makes them. Returns the exit status (1: ``check`` found one stale)."""
    stale = [path for path, text in files.items() if not path.exists() or path.read_text() != text]
    for path in stale:
        if check:
            print(f"{path}: out of date; run {command}")
        else:
            atomic_write_text(path, files[path])
            print(f"wrote {path}")
    return 1 if check and stale else 0


def read_json(path: Path, what: str) -> Any:
    """The JSON in ``path``; a missing or damaged file is refused in one line naming it."""
    from envs.errors import MissingFileError, UserError

    if not path.is_file():
        raise MissingFileError(f"{path}: no {what} there")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: a damaged {what} ({exc})") from None


def file_part(name: str) -> str:
    """``name`` as one part of a file name, reversibly: ASCII letters, digits, ``-`` and
    ``.`` stay, every other character (``_``, ``:``, ``/``, ``%``, spaces, non-ASCII) becomes
    ``%XX`` per UTF-8 byte. Distinct names give distinct parts, none holds a path separator,
    and the ``__`` that joins a file name's parts cannot occur inside one (issue #45: the
    agents ``mod_x:f`` and ``mod:x_f`` shared a record file; ``team/agent`` made a folder)."""
    return "".join(
        c
        if c.isascii() and (c.isalnum() or c in "-.")
        else "".join(f"%{b:02X}" for b in c.encode())
        for c in name
    )


def sha256_bytes(*chunks: bytes) -> str:
    digest = hashlib.sha256()
    for chunk in chunks:
        digest.update(chunk)
    return digest.hexdigest()


def non_finite_counts(tensors: Mapping[str, Any]) -> dict[str, int]:
    """How many NaN or infinite values each floating-point tensor holds (only those with any).

    Takes torch tensors or numpy arrays; integer tensors (step counters, RNG states) can
    hold no such value and are skipped.
    """
    import torch  # lazily: most users of this module never touch a tensor

    counts: dict[str, int] = {}
    for name, value in tensors.items():
        t = torch.as_tensor(value)
        if t.is_floating_point() or t.is_complex():
            bad = int(t.numel() - torch.isfinite(t).sum())
            if bad:
                counts[name] = bad
    return counts


def refuse_non_finite(
    tensors: Mapping[str, Any], what: str, remedy: str, error: type[Exception] = ValueError
) -> None:
    """Raise ``error`` naming the tensors of ``what`` that hold NaN or infinite values.

    A model with such weights still runs (its actions are garbage), so it is refused
    wherever one would be saved, exported or loaded, instead of being measured.
    """
    bad = non_finite_counts(tensors)
    if bad:
        import torch

        total = sum(torch.as_tensor(v).numel() for v in tensors.values())
        names = sorted(bad)
        raise error(
            f"{what} has {sum(bad.values())} of {total} values NaN or infinite, in "
            f"{len(names)} tensor(s) (first: {', '.join(names[:3])}): {remedy}"
        )
