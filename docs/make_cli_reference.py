"""Write docs/cli.md, the command-line reference, from the parser itself.

    .venv/bin/python docs/make_cli_reference.py

The page is generated, never edited by hand: tests/test_cli.py checks that the committed page is
what this script writes for the parser as it is, so a new option cannot go undocumented."""

from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
PAGE = os.path.join(HERE, "cli.md")


def _subcommands(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            return {name: (helps.get(name, ""), sub) for name, sub in action.choices.items()}
    return {}


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _option_rows(sub: argparse.ArgumentParser):
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if action.option_strings:
            name = ", ".join(f"`{s}`" for s in action.option_strings)
            if action.nargs != 0:
                name += f" `{action.metavar or action.dest.upper()}`"
        else:
            name = f"`{action.metavar or action.dest.upper()}`"
        if action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
            default = ""
        else:
            default = f"`{action.default}`"
        choices = f" (one of {', '.join(map(str, action.choices))})" if action.choices else ""
        text = (action.help or "").replace("%%", "%") + choices
        if action.required:
            text = "required; " + text
        yield f"| {name} | {_cell(default)} | {_cell(text)} |"


def render() -> str:
    sys.path.insert(0, os.path.join(HERE, "..", "src"))
    from jaxweave.cli import build_parser

    parser = build_parser()
    parser.prog = "jaxweave"
    lines = [
        "# Command-line reference",
        "",
        "Generated from the parser by `docs/make_cli_reference.py` (do not edit by hand). Every",
        "subcommand exits with 0 on success, 1 on a failure and 2 on bad input, with one line",
        "`jaxweave: error: KEY: reason` on stderr. `PRESET` may be a preset name (`jaxweave presets`)",
        "or a TOML configuration file ([config.md](config.md)).",
        "",
    ]
    for name, (summary, sub) in _subcommands(parser).items():
        sub.prog = f"jaxweave {name}"
        usage = " ".join(sub.format_usage().split())
        if usage.startswith("usage: "):
            usage = usage[len("usage: "):]
        lines += [f"## `jaxweave {name}`", "", summary[0].upper() + summary[1:] + ".", "", "```", usage, "```", ""]
        rows = list(_option_rows(sub))
        if rows:
            lines += ["| argument | default | meaning |", "| --- | --- | --- |", *rows, ""]
    return "\n".join(lines)


if __name__ == "__main__":
    with open(PAGE, "w") as fh:
        fh.write(render())
    print(PAGE)
