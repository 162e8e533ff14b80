"""Trained models that ship inside the package, so that a scene starts its experiment within seconds.

Each scene's Neural ODE (about 100 KB) lies in ``scenes/models/`` as ``NAME.pt`` with ``NAME.json``, its
provenance: the recipe it was built with and that recipe's key, the softsim and library versions and the
device that built it, the command that rebuilds it, its held-out figures and the checkpoint's SHA-256.
``softsim run SCENE`` loads it unless given ``--model`` or ``--rebuild-model``;
``python benchmarks/rebuild_scene_models.py`` builds it again from scratch and compares.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from importlib.resources import files
from pathlib import Path

MODELS = "models"
"""The package directory (below ``scenes``) that holds the shipped checkpoints."""


def default_cache_dir() -> Path:
    """Where scenes keep the models they build: ``$SOFTSIM_CACHE`` if set, else ``~/.cache/softsim``."""
    return Path(os.environ.get("SOFTSIM_CACHE") or Path.home() / ".cache" / "softsim")


def _directory() -> Path:
    return Path(str(files("scenes") / MODELS))


def checkpoint(name: str) -> Path:
    """Path of the shipped checkpoint ``name`` (e.g. ``"arm-square"``).

    Raises:
        FileNotFoundError: if this installation ships no such model (its name and the ones it has).
    """
    path = _directory() / f"{name}.pt"
    if not path.is_file():
        have = sorted(p.stem for p in _directory().glob("*.pt")) if _directory().is_dir() else []
        raise FileNotFoundError(f"no shipped model {name!r} in {_directory()} (shipped: {', '.join(have) or 'none'})")
    return path


def provenance(name: str) -> dict:
    """The provenance record of the shipped checkpoint ``name`` (``NAME.json`` beside it)."""
    return json.loads(checkpoint(name).with_suffix(".json").read_text())


def sha256(path) -> str:
    """SHA-256 of a file's bytes, hex."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def verify(name: str) -> Path:
    """The shipped checkpoint's path, after checking that its bytes are the ones its provenance names.

    Raises:
        ValueError: if the checkpoint was changed since its provenance was written.
    """
    path = checkpoint(name)
    record = provenance(name)
    if sha256(path) != record["sha256"]:
        raise ValueError(f"{path} does not match the SHA-256 in {path.with_suffix('.json').name}; rebuild it")
    return path


def write(name: str, source, record: dict, *, directory=None) -> Path:
    """Copy checkpoint ``source`` to the shipped models as ``name`` with ``record`` (plus its SHA-256).

    Args:
        name: the model's name, the scene's by convention.
        source: the checkpoint to ship.
        record: provenance (recipe, model key, versions, command, held-out figures).
        directory: where to write (default: the package's ``scenes/models``).

    Returns:
        The path written.
    """
    directory = Path(directory) if directory is not None else _directory()
    directory.mkdir(parents=True, exist_ok=True)
    out = directory / f"{name}.pt"
    shutil.copyfile(source, out)
    record = {**record, "sha256": sha256(out)}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    return out
