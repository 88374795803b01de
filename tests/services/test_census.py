"""Census (issue 31): every API route, every ``cef`` and ``cefsim`` command, flag and
choice is called by some test.

What counts as "a test calls it" (read from the sources of ``tests/`` with ``ast``, so
comments, docstrings and this file's own tables never count):

- **Routes.** The entries are the app's routes (``services.api.main.all_routes``: method +
  path template, included routers flattened; HEAD is left out, FastAPI adds it only to
  its own openapi.json route). A route is called when some test makes a request with
  that method on a literal path matching the template: a call ``X.get/post/put/patch/
  delete/head/options(path, ...)``, ``X.request(METHOD, path)`` or ``X.stream(METHOD,
  path)`` whose path is a string or an f-string (a placeholder naming a variable
  assigned a string or f-string in the same file, ``f"{base}/fit"``, is expanded to each
  value assigned; other placeholders stay open). In the path, each ``{param}`` of the
  template matches one segment (a value or an f-string placeholder), a leading
  placeholder or ``http://host:port`` stands for a base URL, and a query string is
  ignored. Paths built at run time (``response.headers["Location"]``, the router walks of
  test_tenancy/test_api_fuzz) do not count: each route needs a request written for it.
- **CLI entries.** The entries are every sub-command (``cef study list``), every option
  string of every optional argument (``cef placement --csv``; ``-q`` and ``--quiet``
  are two entries) and every value of an option with ``choices`` (``cef report --part
  sil``), walked from the argparse parsers ``services.client.cli.build_parser`` and
  ``cefsim.cli.build_parser``. An entry is called when an argument list in ``tests/``
  reaches it: a list or tuple literal passed to the CLI's ``main`` (imported under any
  name), or run with ``subprocess`` as ``BIN / "cef"``, ``"-m", "cefsim.cli"`` and the
  like. The list's string items are parsed as argparse would (sub-command names descend,
  ``--flag value`` and ``--flag=value``); ``*name`` items are expanded from a list
  literal assigned to ``name`` in the same file, and an item naming the variable of a
  ``for`` loop over literals (``for part in ("sdc", "sil")``) takes each of its values.

ALLOWED lists entries that cannot be exercised here, each with the reason; it is empty.
"""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parents[1]

# Entries that truly cannot be exercised in this test environment, with the reason.
# Keep empty unless a route or flag needs something this machine cannot provide.
ALLOWED: dict[str, str] = {}

HTTP_VERBS = {"get", "post", "put", "patch", "delete", "head", "options"}
SUBPROCESS = {"run", "Popen", "check_output", "check_call", "call"}


# ----------------------------------------------------------------------------- sources

def test_sources() -> list[tuple[Path, ast.Module]]:
    return [(path, ast.parse(path.read_text(), str(path))) for path in sorted(TESTS.rglob("*.py"))]


test_sources.__test__ = False  # a helper, not a test


def _text(node: ast.AST) -> str | None:
    """A string literal's value; an f-string with each placeholder as ``{}``."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
    return None


def _string_names(tree: ast.Module) -> dict[str, list[ast.AST]]:
    """Names assigned a string or an f-string somewhere in the file (``base = f"/v1/..."``)."""
    names: dict[str, list[ast.AST]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and _text(node.value) is not None:
            for target in node.targets:
                if isinstance(target, ast.Name):
                    names.setdefault(target.id, []).append(node.value)
    return names


def _texts(node: ast.AST, names: dict[str, list[ast.AST]], depth: int = 0) -> set[str]:
    """Like ``_text``, with a placeholder that is a name assigned a string in the same
    file expanded to that string (each assignment a variant; others stay ``{}``)."""
    if not isinstance(node, ast.JoinedStr):
        text = _text(node)
        return set() if text is None else {text}
    variants = {""}
    for value in node.values:
        if isinstance(value, ast.Constant):
            options = {value.value}
        elif (depth < 3 and isinstance(value.value, ast.Name) and value.value.id in names
              and not value.format_spec):
            options = set().union(*(_texts(v, names, depth + 1) for v in names[value.value.id])) | {"{}"}
        else:
            options = {"{}"}
        variants = {v + o for v in variants for o in options}
    return variants


# ------------------------------------------------------------------------------ routes

def route_entries() -> list[tuple[str, str]]:
    from services.api.main import all_routes, app

    entries = set()
    for route in all_routes(app):
        for method in (route.methods or set()) - {"HEAD"}:
            entries.add((method, route.path))
    return sorted(entries, key=lambda e: (e[1], e[0]))


def template_pattern(template: str) -> re.Pattern:
    parts = re.split(r"(\{[^}]+\})", template)
    body = "".join(r"[^/?#]+" if p.startswith("{") else re.escape(p) for p in parts if p)
    return re.compile(r"(?:\{\}|https?://[^/]+)?" + body)


def requests_in_tests() -> set[tuple[str, str]]:
    """(METHOD, literal path without its query) of every request call in tests/."""
    found = set()
    for _, tree in test_sources():
        names = _string_names(tree)
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            name = node.func.attr
            args = list(node.args) + [k.value for k in node.keywords if k.arg in ("url", "method")]
            if name in HTTP_VERBS and args:
                method, paths = name.upper(), _texts(args[0], names)
            elif name in ("request", "stream") and len(args) >= 2 and _text(args[0]):
                method, paths = _text(args[0]).upper(), _texts(args[1], names)
            else:
                continue
            found |= {(method, path.split("?", 1)[0]) for path in paths}
    return found


def untested_routes() -> list[str]:
    calls = requests_in_tests()
    missing = []
    for method, template in route_entries():
        pattern = template_pattern(template)
        if not any(m == method and pattern.fullmatch(path) for m, path in calls):
            missing.append(f"{method} {template}")
    return missing


# -------------------------------------------------------------------------------- CLIs

def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def cli_entries(prog: str, parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> list[str]:
    """``prog cmd…`` for each sub-command, ``prog cmd… --flag`` per option string and
    ``prog cmd… --flag=value`` per choice."""
    entries = [" ".join((prog, *path))] if path else []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        for option in action.option_strings:
            entries.append(" ".join((prog, *path, option)))
        for choice in action.choices or ():
            entries.append(" ".join((prog, *path, f"{action.option_strings[-1]}={choice}")))
    for name, sub in _subparsers(parser).items():
        entries += cli_entries(prog, sub, (*path, name))
    return entries


def reached(prog: str, parser: argparse.ArgumentParser, tokens: list[str | None]) -> set[str]:
    """The entries an argument list reaches, parsed as argparse would."""
    hit: set[str] = set()
    chain = [((), parser)]  # the parsers descended into, each with its command path
    tokens = list(tokens)
    i = 0
    while i < len(tokens):
        token = tokens[i]
        i += 1
        if token is None:
            continue
        path, current = chain[-1]
        if token.startswith("-") and token != "-":
            option, _, inline = token.partition("=")
            for owner_path, owner in reversed(chain):
                action = owner._option_string_actions.get(option)
                if action is not None and not isinstance(action, argparse._HelpAction):
                    hit.add(" ".join((prog, *owner_path, option)))
                    if action.nargs != 0:
                        value = inline or (tokens[i] if i < len(tokens) else None)
                        if not inline:
                            i += 1
                        if action.choices and value in action.choices:
                            hit.add(" ".join((prog, *owner_path, f"{action.option_strings[-1]}={value}")))
                    break
            continue
        subs = _subparsers(current)
        if token in subs:
            chain.append(((*path, token), subs[token]))
            hit.add(" ".join((prog, *path, token)))
    return hit


def _cli_mains(tree: ast.Module) -> dict[str, str]:
    """Local names bound to a CLI's ``main``: ``{name: "cef" | "cefsim"}``."""
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in ("services.client.cli", "cefsim.cli"):
            for alias in node.names:
                if alias.name == "main":
                    names[alias.asname or alias.name] = "cef" if node.module == "services.client.cli" else "cefsim"
    return names


def _subprocess_prog(items: list[ast.AST]) -> str | None:
    """``cef`` or ``cefsim`` when a subprocess argument list runs that CLI."""
    texts = [_text(item) for item in items[:4]]
    if "-m" in texts:
        module = texts[texts.index("-m") + 1] if texts.index("-m") + 1 < len(texts) else None
        return {"cefsim.cli": "cefsim", "cefsim": "cefsim", "services.client.cli": "cef"}.get(module)
    for item in items[:2]:
        if isinstance(item, ast.Call) and isinstance(item.func, ast.Name) and item.func.id == "str" and item.args:
            item = item.args[0]  # str(BIN / "cef")
        if isinstance(item, ast.BinOp) and isinstance(item.op, ast.Div) and _text(item.right) in ("cef", "cefsim"):
            return _text(item.right)  # BIN / "cef"
        if _text(item) in ("cef", "cefsim"):
            return _text(item)
    return None


def _loop_values(tree: ast.Module) -> dict[str, set[str]]:
    """Names bound by ``for`` loops over literal tuples or lists, with the strings they
    take: ``for part in ("sdc", "sil")`` and ``for part, key in (("sdc", "p_sdc"), ...)``."""
    values: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.For) and isinstance(node.iter, (ast.List, ast.Tuple))):
            continue
        targets = [node.target] if isinstance(node.target, ast.Name) else (
            list(node.target.elts) if isinstance(node.target, ast.Tuple) else [])
        for item in node.iter.elts:
            parts = [item] if len(targets) == 1 else (item.elts if isinstance(item, (ast.List, ast.Tuple)) else [])
            for target, part in zip(targets, parts):
                if isinstance(target, ast.Name) and _text(part) is not None:
                    values.setdefault(target.id, set()).add(_text(part))
    return values


def argument_lists() -> list[tuple[str, list[str | None]]]:
    """(prog, tokens) of every argument list the tests pass to ``cef`` or ``cefsim``; a
    list with a loop variable of literal values (``_loop_values``) once per value."""
    lists = []
    for _, tree in test_sources():
        mains = _cli_mains(tree)
        loops = _loop_values(tree)
        assigned: dict[str, list[list[ast.AST]]] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and isinstance(node.value, (ast.List, ast.Tuple)):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        assigned.setdefault(target.id, []).append(node.value.elts)

        def variants(items: list[ast.AST], depth: int = 0) -> list[list[str | None]]:
            out: list[list[str | None]] = [[]]
            for item in items:
                if isinstance(item, ast.Starred) and isinstance(item.value, ast.Name) and depth < 3:
                    options = [v for elts in assigned.get(item.value.id, []) for v in variants(elts, depth + 1)] or [[None]]
                elif isinstance(item, ast.Name) and item.id in loops:
                    options = [[value] for value in sorted(loops[item.id])]
                else:
                    options = [[_text(item)]]
                out = [done + option for done in out for option in options][:64]
            return out

        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or not node.args or not isinstance(node.args[0], (ast.List, ast.Tuple)):
                continue
            items = node.args[0].elts
            func = node.func
            if isinstance(func, ast.Name) and func.id in mains:
                prog = mains[func.id]
            elif isinstance(func, ast.Attribute) and func.attr in SUBPROCESS and _subprocess_prog(items):
                prog = _subprocess_prog(items)
            else:
                continue
            lists += [(prog, tokens) for tokens in variants(items)]
    return lists


def parsers() -> dict[str, argparse.ArgumentParser]:
    from cefsim.cli import build_parser as cefsim_parser
    from services.client.cli import build_parser as cef_parser

    return {"cef": cef_parser(), "cefsim": cefsim_parser()}


def untested_cli() -> tuple[list[str], list[str]]:
    every, hit = [], set()
    for prog, parser in parsers().items():
        every += cli_entries(prog, parser)
    for prog, tokens in argument_lists():
        hit |= reached(prog, parsers()[prog], tokens)
    return every, [entry for entry in every if entry not in hit]


# ------------------------------------------------------------------------------- tests

def test_every_route_is_called_by_a_test():
    missing = [entry for entry in untested_routes() if entry not in ALLOWED]
    assert len(route_entries()) >= 29
    assert missing == [], f"{len(missing)} of {len(route_entries())} routes have no test calling them: {missing}"


def test_every_cli_command_flag_and_choice_is_called_by_a_test():
    every, missing = untested_cli()
    missing = [entry for entry in missing if entry not in ALLOWED]
    assert len(every) >= 80
    assert missing == [], f"{len(missing)} of {len(every)} CLI entries have no test calling them: {missing}"


def test_allowed_entries_exist():
    """The allow-list names only real entries (a renamed route or flag drops out)."""
    routes = {f"{m} {t}" for m, t in route_entries()}
    every, _ = untested_cli()
    assert set(ALLOWED) <= routes | set(every)


@pytest.mark.parametrize("template, path, matches", [
    ("/v1/campaigns/{campaign_id}/files/{name}", "/v1/campaigns/{}/files/report.json", True),
    ("/v1/campaigns/{campaign_id}/files/{name}", "{}/v1/campaigns/{}/files/{}", True),
    ("/v1/campaigns/{campaign_id}/files/{name}", "/v1/campaigns/{}/files", False),
    ("/v1/campaigns/{campaign_id}", "/v1/campaigns/{}/cancel", False),
    ("/v1/campaigns", "http://127.0.0.1:8000/v1/campaigns", True),
    ("/", "/", True),
    ("/", "/v1/catalog", False),
])
def test_the_route_rule(template, path, matches):
    assert bool(template_pattern(template).fullmatch(path)) is matches


def test_the_cli_rule():
    from services.client.cli import build_parser

    parser = build_parser()
    got = reached("cef", parser, ["--url", None, "study", "list", "--limit", "2", "report", "--part", "sil"])
    assert got == {"cef --url", "cef study", "cef study list", "cef study list --limit"}
    got = reached("cef", parser, [None, "report", None, "--part=sil"])
    assert got == {"cef report", "cef report --part", "cef report --part=sil"}
    assert "cef robot upload --end-link" in cli_entries("cef", parser)
