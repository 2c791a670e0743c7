"""MkDocs hook: the CLI reference page, generated from ``casn``'s argparse parser.

A page holding the line ``<!-- casn-cli-reference -->`` gets, in its place, one section
per ``casn`` subcommand: its description, usage line and examples, and a table of every
option (flags, default, choices, help) as :func:`casn_marl.cli.build_parser` defines them at build time, so the
page follows new flags without anyone editing it. ``tests/docs/test_docs.py`` checks that the
generated text names every option of every subcommand.
"""

from __future__ import annotations

import argparse
import html
import sys
from pathlib import Path

MARKER = "<!-- casn-cli-reference -->"


def _parser() -> argparse.ArgumentParser:
    root = str(Path(__file__).resolve().parents[2])
    if root not in sys.path:  # the repository's package, also when mkdocs runs elsewhere
        sys.path.insert(0, root)
    from casn_marl.cli import build_parser

    return build_parser()


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """``{name: subparser}`` in the order ``casn --help`` lists them."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _cell(text: str) -> str:
    return html.escape(" ".join(str(text).split()), quote=False).replace("|", "&#124;")


def _code(text: str) -> str:
    return f"<code>{_cell(text)}</code>"


def required(action: argparse.Action) -> bool:
    """Whether the command needs ``action``: argparse marks a ``nargs="*"`` positional
    without a default required, yet it takes none."""
    return action.required and action.nargs not in ("?", "*")


def _default(action: argparse.Action) -> str:
    if required(action):
        return "required"
    if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
        return "off" if action.default is False else "on"
    if action.default is None or action.default == []:
        return "not set"
    if action.default is argparse.SUPPRESS:
        return ""
    return _code(action.default)


def _help(action: argparse.Action) -> str:
    text = action.help or ""
    if "%(" in text:
        text = text % {**vars(action), "prog": ""}
    if isinstance(action, argparse._AppendAction):
        text += " (repeatable)" if "repeatable" not in text else ""
    return _cell(text)


def _usage(name: str, sub: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter(prog=f"casn {name}", width=100)
    formatter.add_usage(sub.usage, sub._actions, sub._mutually_exclusive_groups, prefix="")
    return formatter.format_help().strip()


def reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The generated Markdown: a section per subcommand, a row per option."""
    parser = parser or _parser()
    helps = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
    out = []
    for name, sub in subcommands(parser).items():
        about = " ".join((sub.description or helps.get(name) or "").split())
        out += [f"## `casn {name}`", "", html.escape(about, quote=False), ""]
        out += ["```text", _usage(name, sub), "```", ""]
        if sub.epilog:  # the examples of its --help
            out += ["```text", sub.epilog.strip(), "```", ""]
        out += ["| option | default | choices | what it sets |", "|---|---|---|---|"]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            if action.option_strings:
                value = "" if action.nargs == 0 else f" {action.metavar or action.dest.upper()}"
                flags = ", ".join(f"{flag}{value}" for flag in action.option_strings)
            else:
                flags = action.metavar or action.dest
                if action.nargs in ("*", "+"):
                    flags += " ..."
            choices = ", ".join(_code(c) for c in action.choices) if action.choices else ""
            out.append(f"| {_code(flags)} | {_default(action)} | {choices} | {_help(action)} |")
        out.append("")
    return "\n".join(out)


def on_page_markdown(markdown, page, config, files):
    if MARKER in markdown:
        return markdown.replace(MARKER, reference())
    return markdown
