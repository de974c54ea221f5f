"""Write the experiment-schema tables of ``docs/experiments.md``: ``python -m tools.schema_table``.

The tables are read off the config's pydantic models (every key, its type, default and
description) and the signal registry (each signal class's ``parameters``, :mod:`trms_sim.signals`),
so no key is documented by hand; ``tests/test_docs_current.py`` checks the block is current.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel

from tools.docgen import markdown_table, replace_block
from trms_sim import signals as sig
from trms_sim.config import ControllerConfig, Experiment, model_in
from trms_sim.quantities import SEED_LIMIT

__all__ = ["COMMAND", "schema_markdown", "main"]

ROOT = Path(__file__).resolve().parent.parent
COMMAND = "python -m tools.schema_table"


def _bounds(metadata: Sequence[Any]) -> list[str]:
    """Return the numeric bounds of an ``Annotated`` field's metadata (``> 0``, ``<= 2**63``)."""
    bounds = []
    for meta in metadata:
        for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            for m in getattr(meta, "metadata", [meta]):
                if getattr(m, attr, None) is not None:
                    v = getattr(m, attr)
                    bounds.append(f"{sym} {'2**63' if v == SEED_LIMIT else v}")
    return bounds


def _type_name(ann: Any) -> str:
    """Return a short human name for a field annotation (``float > 0``, ``[float, float]``)."""
    import types
    import typing

    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Annotated:
        base, bounds = _type_name(args[0]), _bounds(args[1:])
        return " ".join([base, *bounds]) if bounds else base
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" (optional)" if type(None) in args else "")
    if origin is tuple:
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is list:
        return f"list of {_type_name(args[0])}"
    if origin is dict:
        return "table"
    if origin is Literal:
        return "one of " + ", ".join(f"`{a}`" for a in args)
    return getattr(ann, "__name__", str(ann))


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _default_text(fld: Any) -> str:
    """Return a field's default as the docs show it: ``required``, or the value's repr."""
    if fld.is_required():
        return "required"
    if fld.default_factory is not None:
        # A factory default (an empty list or table) has no plain default: show what it makes.
        return repr(fld.default_factory())
    return repr(fld.default)


def _rows(model: type[BaseModel], prefix: str) -> list[tuple[str, str, str, str]]:
    rows = []
    for name, fld in model.model_fields.items():
        key = f"{prefix}{name}"
        sub = model_in(fld.annotation)
        default = _default_text(fld)
        if (
            sub is not None
            and sub.__name__ not in ("BaseModel",)
            and not key.startswith(("references.", "disturbances"))
        ):
            rows.append((key, "table", "", _cell(fld.description or "")))
            rows.extend(_rows(sub, f"{key}." if sub is not ControllerConfig else f"{key}[]."))
            continue
        # pydantic moves a bare Annotated's constraints into the field's own metadata.
        ann = Annotated[(fld.annotation, *fld.metadata)] if fld.metadata else fld.annotation
        rows.append((key, _cell(_type_name(ann)), _cell(default), _cell(fld.description or "")))
    return rows


def schema_markdown() -> str:
    """Return Markdown tables of every config key and every signal type's parameters."""
    out = [markdown_table(["key", "type", "default", "meaning"], _rows(Experiment, ""))]
    for role, title in (
        ("reference", "Reference types (`references.x1`, `references.x2`)"),
        ("disturbance", "Disturbance types (`[[disturbances]]`, with `joint`)"),
        (
            "input",
            "Input signal types (the `open_loop` controller's `u1`, `u2`; values in the "
            "plant's input unit)",
        ),
    ):
        out.append(f"### {title}")
        unit = sig.UNIT_OF_ROLE[role]
        for typ, cls in sig.signal_types(role).items():
            rows = [
                (
                    spec.key(unit),
                    _cell(_type_name(spec.annotation)),
                    "required" if spec.default is sig.REQUIRED else repr(spec.default),
                    _cell(spec.description),
                )
                for spec in cls.parameters
            ]
            out.append(
                f'`type = "{typ}"`\n\n'
                + markdown_table(["parameter", "type", "default", "meaning"], rows)
            )
    return "\n\n".join(out)


def main() -> int:
    """Rewrite the ``schema`` block of ``docs/experiments.md``; return 0."""
    replace_block(ROOT / "docs" / "experiments.md", "schema", schema_markdown(), COMMAND)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
