"""The HTTP reference, from the oracle's OpenAPI schema (``app.openapi()``).

Every operation with its summary, description, parameters, body and answers, then every
schema of ``components`` with its fields. Routes the schema leaves out (``/docs``, its assets,
the OpenAPI document itself, and any other route with ``include_in_schema=False``) get a table
of their own, so that no route of the app is missing (``tests/docs``).
"""

from __future__ import annotations

import inspect
import tempfile
from pathlib import Path
from typing import Any

from docs_gen import cell


def app() -> Any:
    """The oracle's app as ``python -m oracle_service`` builds it (nothing opened: the
    lifespan, which opens the stores, does not run)."""
    from oracle_service.http.app import create_app
    from oracle_service.settings import Settings

    return create_app(Settings(cache_dir=Path(tempfile.gettempdir()) / "oracle-docs-unused"))


def anchor(method: str, path: str) -> str:
    slug = "".join(ch if ch.isalnum() else "-" for ch in f"{method}-{path}".lower())
    return "-".join(part for part in slug.split("-") if part)


def _ref(schema: dict[str, Any]) -> str:
    """A schema's short form: a link to its table, or its type."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return f"[`{name}`](#schema-{name.lower()})"
    if "anyOf" in schema:
        return " or ".join(_ref(s) for s in schema["anyOf"])
    if "oneOf" in schema:
        return " or ".join(_ref(s) for s in schema["oneOf"])
    if "allOf" in schema:
        return " and ".join(_ref(s) for s in schema["allOf"])
    if "enum" in schema:
        return " | ".join(f"`{v}`" for v in schema["enum"])
    if "const" in schema:
        return f"`{schema['const']}`"
    kind = schema.get("type")
    if kind == "array":
        items = schema.get("items", {})
        return f"array of {_ref(items) if items else 'anything'}"
    if kind == "object" and "additionalProperties" in schema:
        extra = schema["additionalProperties"]
        return f"object of {_ref(extra) if isinstance(extra, dict) else 'anything'}"
    if kind == "null":
        return "null"
    return str(kind or "any")


def _bounds(schema: dict[str, Any]) -> str:
    parts = []
    for key, sign in (("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"),
                      ("exclusiveMaximum", "<"), ("minItems", "items ≥"),
                      ("maxItems", "items ≤"), ("minLength", "length ≥"),
                      ("maxLength", "length ≤")):  # fmt: skip
        if key in schema:
            parts.append(f"{sign} {schema[key]}")
    for option in schema.get("anyOf", []):
        found = _bounds(option)
        if found:
            parts.append(found)
    return ", ".join(parts)


def _operation(method: str, path: str, op: dict[str, Any]) -> list[str]:
    lines = [f"### `{method.upper()} {path}` {{ #{anchor(method, path)} }}", ""]
    if op.get("summary"):
        lines += [f"**{op['summary']}**", ""]
    if op.get("description"):
        lines += [op["description"].strip(), ""]
    params = op.get("parameters", [])
    if params:
        lines += ["| parameter | in | type | required | |", "|---|---|---|---|---|"]
        for p in params:
            lines.append(
                f"| `{p['name']}` | {p.get('in', '')} | {cell(_ref(p.get('schema', {})))} | "
                f"{'yes' if p.get('required') else 'no'} | {cell(p.get('description', ''))} |"
            )
        lines.append("")
    body = op.get("requestBody")
    if body:
        for kind, media in body.get("content", {}).items():
            schema = media.get("schema", {})
            if schema.get("properties"):
                title = schema.get("title", "")
                lines += [f"Body ({kind}){': ' + title if title else ''}:", "", *_fields(schema)]
            else:
                lines += [f"Body ({kind}): {_ref(schema)}", ""]
    if op.get("security"):
        names = sorted({name for entry in op["security"] for name in entry})
        lines += [f"Keys: {', '.join(f'`{n}`' for n in names)}", ""]
    lines += ["| status | answer | body |", "|---|---|---|"]
    for status, answer in op.get("responses", {}).items():
        kinds = answer.get("content", {})
        shown = "; ".join(
            f"{kind}: {_ref(media['schema'])}" if media.get("schema") else kind
            for kind, media in kinds.items()
        )
        lines.append(f"| {status} | {cell(answer.get('description', ''))} | {cell(shown)} |")
    return [*lines, ""]


def _fields(schema: dict[str, Any]) -> list[str]:
    required = set(schema.get("required", []))
    lines = ["| field | type | required | default | bounds | |", "|---|---|---|---|---|---|"]
    for field, prop in schema.get("properties", {}).items():
        default = f"`{prop['default']}`" if "default" in prop else ""
        lines.append(
            f"| `{field}` | {cell(_ref(prop))} | {'yes' if field in required else 'no'} | "
            f"{cell(default)} | {cell(_bounds(prop))} | {cell(prop.get('description', ''))} |"
        )
    return [*lines, ""]


def _schema(name: str, schema: dict[str, Any]) -> list[str]:
    lines = [f"### `{name}` {{ #schema-{name.lower()} }}", ""]
    if schema.get("description"):
        lines += [schema["description"].strip(), ""]
    if not schema.get("properties"):
        return [*lines, f"Type: {_ref(schema)}", ""]
    return [*lines, *_fields(schema)]


def hidden_routes(application: Any) -> list[tuple[str, str, str]]:
    """(path, methods, what) of the routes the OpenAPI schema leaves out."""
    from fastapi.routing import APIRoute

    found = []
    for route in application.routes:
        path = getattr(route, "path", None)
        if path is None or (isinstance(route, APIRoute) and route.include_in_schema):
            continue
        methods = getattr(route, "methods", None)
        if methods:
            doc = inspect.getdoc(getattr(route, "endpoint", None)) or ""
            what = doc.split("\n\n")[0]
        else:  # a mount: static files
            what = "files served under this path"
        found.append((path, ", ".join(sorted(methods or {"GET"})), what))
    return found


def page(application: Any | None = None) -> str:
    application = application or app()
    spec = application.openapi()
    info = spec.get("info", {})
    lines = [
        "# HTTP reference",
        "",
        "<!-- Generated by docs_gen/http.py from the app's OpenAPI schema at every build: edit",
        "     the routes and schemas in oracle_service, not this page. -->",
        "",
        f"{info.get('title', 'The oracle')} {info.get('version', '')}, OpenAPI "
        f"{spec.get('openapi', '')}. A running oracle serves the same schema at "
        "`/openapi.json`, and its interactive pages at `/docs` and `/redoc`. The "
        "[oracle guide](../guides/oracle.md) explains the routes with examples.",
        "",
        "## Routes",
        "",
        "| method | path | |",
        "|---|---|---|",
    ]
    for path, ops in spec.get("paths", {}).items():
        for method, op in ops.items():
            lines.append(
                f"| {method.upper()} | [`{path}`](#{anchor(method, path)}) | "
                f"{cell(op.get('summary', ''))} |"
            )
    hidden = hidden_routes(application)
    if hidden:
        lines += ["", "Outside the schema:", "", "| method | path | |", "|---|---|---|"]
        lines += [f"| {m} | `{p}` | {cell(what)} |" for p, m, what in hidden]
    schemes = spec.get("components", {}).get("securitySchemes", {})
    if schemes:
        lines += ["", "## Keys", "", "| name | header | |", "|---|---|---|"]
        for name, scheme in schemes.items():
            lines.append(
                f"| `{name}` | `{scheme.get('name', '')}` | {cell(scheme.get('description', ''))} |"
            )
    lines += ["", "## Operations", ""]
    for path, ops in spec.get("paths", {}).items():
        for method, op in ops.items():
            lines += _operation(method, path, op)
    lines += ["## Schemas", ""]
    for name, schema in spec.get("components", {}).get("schemas", {}).items():
        lines += _schema(name, schema)
    return "\n".join(lines).rstrip() + "\n"
