"""The catavs error tree.

Every error a user can cause derives from :class:`CatavsError`; its message says what was wrong
and, where it helps, what to do. The CLI turns any ``CatavsError`` into one line on stderr and exit
code 2. Anything else escaping is a bug.
"""

from __future__ import annotations

import difflib
import re


class CatavsError(Exception):
    """Base of every error catavs raises on purpose."""


class ShapeError(CatavsError, ValueError):
    """An array argument has the wrong shape (the message shows the shape received)."""


class GeometryError(CatavsError, ValueError):
    """A geometric configuration the model cannot handle (a line through the mirror centre, ...)."""


class DegenerateConfigurationError(GeometryError):
    """A degenerate configuration was reached (n_z = 0, rank-deficient task, theta = pi/2, ...)."""


class ScenarioError(CatavsError):
    """A scenario is unknown, malformed or physically impossible (the message names the field)."""


class RecordingError(CatavsError):
    """An MCAP file is missing, unreadable or not a catavs recording."""


# " at /root/.cargo/.../orchestrator.rs:447." (Rust), "File "/x/y.py", line 3", "/x/y.py:12: ..."
_SOURCE_PATH = re.compile(
    r"\s*\bat\s+\S+\.(?:rs|py|c|cc|cpp|h|hpp)(?::\d+)+\.?"
    r"|\s*File \"[^\"]+\", line \d+,?"
    r"|\S*/\S+\.(?:rs|py|c|cc|cpp|h|hpp)(?::\d+)+:?"
)


def clean_message(text: str) -> str:
    """``text`` on one line without source paths of any language (a Zenoh error ends with the Rust
    file and line it was raised at: of no use to a user)."""
    text = _SOURCE_PATH.sub("", str(text))
    text = re.sub(r"\(\s*\)", "", text)
    return " ".join(text.split()).replace(" )", ")").replace("!)", ")")


def _ranked(errors: list[dict]) -> list[dict]:
    """Unknown fields first (a typo also reports the correct field as missing: the typo is the cause)."""
    return sorted(errors, key=lambda e: e.get("type") != "extra_forbidden")


def _siblings(errors: list[dict], loc: tuple, model) -> list[str]:
    """Field names that could be meant at ``loc``'s level: those reported missing beside it, and
    the fields of ``model``'s sub-models at that path when a model is given."""
    parent = tuple(loc[:-1])
    names = {str(e["loc"][-1]) for e in errors if e.get("type") == "missing" and tuple(e["loc"][:-1]) == parent}
    if model is not None:
        names |= _fields_at(model, parent)
    return sorted(names)


def _fields_at(model, path: tuple) -> set[str]:
    """Names of the fields of every pydantic model reachable from ``model`` along ``path`` (list
    indices, dict keys and union tags are crossed)."""
    import typing

    def models_in(annotation) -> list:
        if isinstance(annotation, type) and hasattr(annotation, "model_fields"):
            return [annotation]
        return [m for arg in typing.get_args(annotation) for m in models_in(arg)]

    current = [model]
    for part in path:
        nxt = []
        for m in current:
            field = m.model_fields.get(str(part)) if isinstance(part, str) else None
            if field is not None:
                nxt += models_in(field.annotation)
        # a list index, a dict key or a union's tag: stay on the same models
        current = nxt or ([] if isinstance(part, str) and any(str(part) in m.model_fields for m in current)
                          else current)
    return {name for m in current for name in m.model_fields}


def first_error(exc, whole: str = "(file)", model=None, skip=lambda part: False) -> str:
    """``"<field.path>: <message>"`` of the most telling error of a pydantic ``ValidationError``
    (``whole`` names the place when the error is about the whole input): the one-line form every
    loader uses. An unknown field comes first and names the field meant (``displacment: unknown
    field (did you mean displacement?)``), from the fields missing beside it or, given the root
    ``model``, its fields at that place. ``skip(part)`` drops location parts (union tags)."""
    errors = _ranked(exc.errors())
    first = errors[0]
    loc = tuple(p for p in first["loc"] if not skip(p))
    where = ".".join(str(p) for p in loc) or whole
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    if first.get("type") == "extra_forbidden" and loc:
        near = difflib.get_close_matches(str(loc[-1]), _siblings(errors, first["loc"], model), n=1, cutoff=0.6)
        hint = f" (did you mean {'.'.join(str(p) for p in loc[:-1] + (near[0],))}?)" if near else ""
        others = len([e for e in errors[1:] if not (e.get("type") == "missing" and near
                                                     and str(e["loc"][-1]) == near[0])])
        more = f" (and {others} more)" if others else ""
        return f"{where}: unknown field{hint}{more}"
    return f"{where}: {first['msg']}{more}"


def validation_reason(exc) -> tuple[str, str]:
    """``(reason, detail)`` of a pydantic ``ValidationError`` of a message: the drop-counter name
    (``bad_json``, ``not_finite``, ``extra_field``, else ``invalid``) and the one-line detail
    (:func:`first_error`). The wire decoder and the recording readers count damaged messages by it."""
    types = {e["type"] for e in exc.errors()}
    detail = f"{exc.error_count()} errors; first at {first_error(exc, '(message)')}"
    for reason, kind in (("bad_json", "json_invalid"), ("not_finite", "finite_number"),
                         ("extra_field", "extra_forbidden")):
        if kind in types:
            return reason, detail
    return "invalid", detail
