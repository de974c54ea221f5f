"""Where the shipped MJCF models live, found by name (as Gymnasium's MuJoCo envs do)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["MODELS_DIR", "model_path", "available_models"]


def _models_dir() -> Path:
    # An installed wheel carries the models inside the package (pyproject maps models/ to
    # trms_sim/models); a source checkout or an editable install has them at the top.
    packaged = Path(__file__).resolve().parent / "models"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parent.parent / "models"


MODELS_DIR = _models_dir()
"""Where the shipped models are: ``trms_sim/models`` in a wheel, else the repository's
``models/`` folder."""


def available_models() -> list[str]:
    """Return the names (file stems) of the shipped models."""
    return sorted(p.stem for p in MODELS_DIR.glob("*.xml"))


def model_path(name_or_path: str | Path = "trms") -> Path:
    """Resolve a shipped model name (``"trms"``) or a path to an existing MJCF file.

    Raises:
        FileNotFoundError: naming the path and the shipped models, when nothing matches.
    """
    candidate = Path(name_or_path)
    if candidate.suffix == "" and (MODELS_DIR / f"{candidate}.xml").is_file():
        return MODELS_DIR / f"{candidate}.xml"
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(
        f"model {str(name_or_path)!r} not found: not a file, and not one of the shipped models "
        f"({', '.join(available_models())})"
    )
