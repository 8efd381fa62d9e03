"""Validation errors as the user wrote the request: one issue per bad field, its path
without pydantic's union branch names. The HTTP API's problem details and the command line
both say them."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["FieldIssue", "InnerRequestError", "field_issues", "invalid_request", "user_path"]


class InnerRequestError(ValueError):
    """A request held as JSON inside another (a sweep's or a trade-off's ``base``) is invalid
    at one combination of the varied values: its pydantic errors, located under ``at`` in
    the outer request, so that each can be named at its own field."""

    def __init__(self, combination: dict[str, Any], errors: list[Any], at: tuple[str, ...]) -> None:
        first = errors[0]
        where = ".".join(str(x) for x in first["loc"])
        super().__init__(f"the combination {combination}: {where}: {first['msg']}")
        self.combination, self.errors, self.at = combination, errors, at


@dataclass(frozen=True)
class FieldIssue:
    path: str  # e.g. system.tau
    message: str
    type: str  # pydantic's error type, e.g. greater_than


def user_path(loc: tuple[Any, ...], body: Any) -> str:
    """The location ``loc`` inside ``body`` as the user wrote it.

    Pydantic puts the tag of a discriminated union (a system "type" or an objective "name"),
    or the branch of another union ("list[...]", "none"), into the location; walking the
    request body drops those steps again.
    """
    parts: list[str] = []
    node = body
    for step in loc:
        tags = (node.get("type"), node.get("name")) if isinstance(node, dict) else ()
        branch = isinstance(node, list) and not isinstance(step, int)
        if (step in tags and step not in node) or branch:
            continue
        parts.append(str(step))
        node = (
            node.get(step)
            if isinstance(node, dict)
            else (
                node[step]
                if isinstance(node, list) and isinstance(step, int) and step < len(node)
                else None
            )
        )
    return ".".join(parts)


def _inner(errors: Iterable[Mapping[str, Any]]) -> Iterable[Mapping[str, Any]]:
    """Each error of an inner request at its own place in the outer one (still a
    "value_error" of the outer request: its schema takes any JSON there)."""
    for err in errors:
        inner = (err.get("ctx") or {}).get("error")
        if not isinstance(inner, InnerRequestError):
            yield err
            continue
        for e in inner.errors:
            yield {
                "loc": (*err.get("loc", ()), *inner.at, *e["loc"]),
                "msg": f"{e['msg']} (at {inner.combination})",
                "type": "value_error",
            }


def field_issues(errors: Iterable[Mapping[str, Any]], body: Any) -> list[FieldIssue]:
    """Pydantic's ``errors()`` of ``body`` as issues. An optional field that fails reports
    its "or null" branch too: that one says nothing and is left out."""
    issues = [
        FieldIssue(
            path=user_path(tuple(err.get("loc", ())), body),
            message=str(err.get("msg", "invalid")),
            type=str(err.get("type", "")),
        )
        for err in _inner(errors)
    ]
    wrong = [i.path for i in issues if i.type != "none_required"]
    return [
        i
        for i in issues
        if i.type != "none_required" or not any(w.startswith(i.path) for w in wrong)
    ]


def invalid_request(errors: Iterable[Mapping[str, Any]], raw: str) -> str:
    """One line for an invalid request given as JSON text: its bad fields and what is wrong
    with each ("not JSON" when it does not parse)."""
    try:
        body = json.loads(raw)
    except json.JSONDecodeError as exc:
        return f"invalid request: not JSON ({exc})"
    issues = field_issues(errors, body)
    said = "; ".join(f"{i.path}: {i.message}" for i in issues)
    return f"invalid request, {len(issues)} field(s): {said}"
