"""The options several ``casn`` subcommands share, checked one way: ``--device``,
``--human-policy``, ``--cases``, ``--layout`` and ``--policy``, the old spellings kept as deprecated
aliases that still work and warn, and the subcommands' ``--help`` layout (a description
and examples)."""

from __future__ import annotations

import argparse
import sys

__all__ = [
    "check_device",
    "check_layout",
    "device_option",
    "layout_option",
    "human_policy_option",
    "cases_option",
    "renamed_option",
    "policy_args",
    "subcommand",
    "warn",
]


def check_device(device: str | None) -> None:
    """``--device``: a torch device this machine has (None: the default), checked as every
    device is (:func:`casn_marl.checks.check_device`)."""
    if device is not None:
        from .checks import check_device as check

        check("--device", device)


def device_option(parser, default: str | None = "cpu", what: str = "") -> None:
    """``--device`` (``what`` words a None default); :func:`check_device` checks it."""
    shown = f"default {default}" if default else what
    parser.add_argument("--device", default=default, help=f"torch device ({shown})")


def check_layout(layout: str | None) -> None:
    """``--layout``: a shipped layout's name or a layout file, read to check it (None: the
    default); a bad one raises a ``ValueError`` naming ``--layout`` and the file."""
    if layout is not None:
        from .layouts import load_layout

        try:
            load_layout(layout)
        except ValueError as exc:
            text = str(exc).removeprefix("layout: ")
            raise ValueError(f"--layout: {text}") from None


def layout_option(parser, what: str) -> None:
    """``--layout NAME|FILE`` (``what`` words its default); :func:`check_layout` checks it."""
    parser.add_argument(
        "--layout",
        metavar="NAME|FILE",
        help=f"the site: a shipped layout (open, corridor, room, site) or a layout TOML "
        f"file ({what})",
    )


def human_policy_option(parser, default: str | None = "orca", what: str = "") -> None:
    """``--human-policy``: one worker policy (``what`` words a None default)."""
    shown = f"default {default}" if default else what
    parser.add_argument(
        "--human-policy",
        default=default,
        help=f"the workers' policy: orca, social_force, constant_velocity, linear, static, "
        f"or a registered name ({shown})",
    )


def warn(message: str) -> None:
    """One ``casn: warning:`` line on stderr."""
    print(f"casn: warning: {message}", file=sys.stderr)


class Renamed(argparse._StoreAction):
    """An option whose first spelling is its name; the others are deprecated spellings that
    still work and warn."""

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string != self.option_strings[0]:
            warn(f"{option_string} is deprecated here; use {self.option_strings[0]}")
        setattr(namespace, self.dest, values)


def renamed_option(parser, name: str, *old: str, help: str, **kwargs) -> None:
    """``name``, also spelled ``old`` (deprecated)."""
    spellings = " and ".join(old)
    parser.add_argument(
        name, *old, action=Renamed, help=f"{help}; {spellings}: deprecated spelling", **kwargs
    )


def cases_option(parser, help: str = "test cases (default 500)") -> None:
    renamed_option(parser, "--cases", "--episodes", type=int, default=500, metavar="N", help=help)


def policy_args(args, many: bool):
    """``--policy``, or the positional robot policy of earlier releases (deprecated)."""
    old = args.old_policy
    if old in (None, []):
        return (args.policy or []) if many else (args.policy or "orca")
    warn(f"the positional robot policy of casn {args.command} is deprecated; use --policy")
    if not many:
        if args.policy is not None:
            raise ValueError("--policy: give the robot policy once (--policy or positional)")
        return old
    return (args.policy or []) + list(old)


def subcommand(sub, name: str, help: str, description: str, examples: str):
    """A subcommand whose ``--help`` shows its description and examples as written."""
    return sub.add_parser(
        name,
        help=help,
        description=description,
        epilog="examples:\n" + examples,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
