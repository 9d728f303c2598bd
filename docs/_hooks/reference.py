"""MkDocs hook: writes the two reference pages at build time, so they can never go stale.

- ``reference/cli.md`` from the parser of the ``casadi-hbm`` command
  (:func:`casadi_hbm.cli.build_parser`): every subcommand with its help and description, its
  usage line and a table of its arguments (flags, value, default, help text as ``--help`` shows
  it, ``%(default)s`` expanded).
- ``reference/api.md`` from ``casadi_hbm.__all__``: every public name, grouped by the module that
  defines it (in the order of the pipeline), rendered by mkdocstrings from its docstring.  A name
  added to ``__all__`` appears without editing this file; a module not listed in
  ``MODULE_ORDER`` gets its own section at the end.

The pages are generated in memory (``File.generated``), never written into ``docs/``.  The
tables of ``outputs.md`` are filled in from the data files they describe
(``<!-- verification-table -->``, ``<!-- robustness-table -->``), so no number is typed in.
"""
from __future__ import annotations

import argparse
import html
import importlib
import os
import re
import sys
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]

MODULE_ORDER = (
    ("system", "The structure: matrices, contacts, excitation"),
    ("harmonics", "Harmonic layout and the linear operator"),
    ("laws", "Contact laws: one class each, and what is generated from it"),
    ("contact_laws", "2D and 3D friction contacts (normal motion, separation)"),
    ("microslip", "The unilateral gap spring and the Iwan micro-slip element"),
    ("friction", "The friction law (AFT)"),
    ("residual", "The HBM residual"),
    ("protocol", "The residual contract every solver uses"),
    ("condense", "Exact condensation"),
    ("solve", "Newton (the one loop) and a fixed frequency"),
    ("continuation", "Continuation: problem and algorithms"),
    ("peaks", "Peaks of a branch"),
    ("results", "Branches"),
    ("records", "Response measures along a branch"),
    ("bladed_disk", "The bladed disk of the paper"),
    ("mistuning", "Mistuning"),
    ("study", "Parameter studies (grids of cases)"),
    ("timesim", "Time integration (verification)"),
    ("stability", "Stability"),
    ("design", "Design optimisation of any parameter"),
    ("optimize", "Damper design by optimisation"),
    ("_threads", "BLAS threads"),
)
"""Sections of the API page: (module, title), in the order a computation flows."""

EXTRA = (("paper", "The paper's studies",
          ("reproduce", "fig2_harmonics", "fig3_normal_load", "fig4_fluctuation")),
         ("checks", "One response of the bladed disk and its checks",
          ("run_frf", "frf_truncation", "truncation_check", "verify")),
         ("truncation", "Truncation estimate and adaptive harmonic selection",
          ("estimate_truncation", "TruncationEstimate", "reference_harmonics",
           "select_harmonics", "HarmonicSelection")),
         ("residual_cache", "Built residuals, shared",
          ("cached_residual", "compiles")))
"""Objects outside ``__all__`` that the tutorials use: (module, title, names)."""


def _import(name):
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    return importlib.import_module(name)


# -- CLI page ---------------------------------------------------------------------------------
def _cell(text, code=False) -> str:
    """Text for one Markdown table cell: whitespace folded, pipes escaped, and in plain text
    ``<``, ``>``, ``&`` as entities (a help text's ``<grid name>`` is text, not an HTML tag;
    a code span shows its characters as they are)."""
    text = " ".join(str(text).split())
    return (text if code else html.escape(text, quote=False)).replace("|", "\\|")


def _expand_help(parser, action) -> str:
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    return parser._get_formatter()._expand_help(action)      # %(default)s etc., as --help


def _value(action) -> str:
    if action.nargs == 0:
        return ""
    if not action.option_strings:
        return ""                                    # a positional: its name says it
    if action.choices is not None:
        text = ",".join(map(str, action.choices))
        return f"`{{{text}}}`" if action.nargs != "?" else f"`[{{{text}}}]`"
    metavar = action.metavar or (action.dest if not action.option_strings
                                 else action.dest.upper())
    return f"`{metavar}`"


def _default(action) -> str:
    if action.nargs == 0 or action.default in (None, argparse.SUPPRESS) or action.required:
        return ""
    return f"`{action.default}`"


def _subparsers(parser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {c.dest: c.help for c in a._choices_actions}
            for name, sub in a.choices.items():
                yield name, sub, helps.get(name) or ""


def _arguments_table(parser) -> list[str]:
    rows = ["| argument | value | default | description |", "|---|---|---|---|"]
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        flags = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.metavar or a.dest}`"
        rows.append(f"| {flags} | {_cell(_value(a), True)} | {_cell(_default(a), True)} | "
                    f"{_cell(_expand_help(parser, a))} |")
    return rows


def cli_page() -> str:
    cli = _import("casadi_hbm.cli")
    parser = cli.build_parser()
    lines = ["# Command-line reference", "",
             "Generated at build time from the parser of the `casadi-hbm` command "
             "(`casadi_hbm.cli.build_parser`): what you read here is what `--help` prints.",
             "",
             "```text", parser.format_usage().strip(), "```", ""]
    if parser.description:
        lines += [" ".join(parser.description.split()), ""]
    top = [a for a in parser._actions if a.option_strings
           and not isinstance(a, argparse._HelpAction)]
    if top:
        lines += ["## Options of `casadi-hbm`", ""]
        lines += _arguments_table(parser) + [""]
    for name, sub, short in _subparsers(parser):
        lines += [f"## `casadi-hbm {name}`", ""]
        if short:
            lines += [_cell(short)[0].upper() + _cell(short)[1:] + ".", ""]
        if sub.description and sub.description != short:
            lines += [" ".join(sub.description.split()), ""]
        lines += ["```text", sub.format_usage().strip(), "```", ""]
        lines += _arguments_table(sub) + [""]
    return "\n".join(lines)


# -- API page ---------------------------------------------------------------------------------
def _first_line(module) -> str:
    doc = (module.__doc__ or "").strip()
    return doc.split("\n\n")[0].replace("\n", " ") if doc else ""


def api_page() -> str:
    pkg = _import("casadi_hbm")
    by_module: dict[str, list[str]] = {}
    for name in pkg.__all__:
        obj = getattr(pkg, name)
        mod = getattr(obj, "__module__", "casadi_hbm") or "casadi_hbm"
        by_module.setdefault(mod.rsplit(".", 1)[-1], []).append(name)
    order = [m for m, _ in MODULE_ORDER if m in by_module]
    order += sorted(set(by_module) - set(order))
    titles = dict(MODULE_ORDER)
    lines = ["# Python API reference", "",
             "Generated at build time from `casadi_hbm.__all__` and the docstrings: every "
             "public name, grouped by the module that defines it. Import them from the "
             "package (`import casadi_hbm as ch; ch.trace_frf(...)`); everything not listed "
             "here may change. Units are SI; frequencies named `*_hz` are in Hz, `omega` in "
             "rad/s (see [the model](../model.md#units)).", ""]
    for mod in order:
        module = _import(f"casadi_hbm.{mod}")
        lines += [f"## {titles.get(mod, mod)}", "", f"Module `casadi_hbm.{mod}`:", "",
                  f"::: casadi_hbm.{mod}", "    options:", "      members: false",
                  "      show_root_heading: false", "      show_root_toc_entry: false", ""]
        for name in by_module[mod]:
            lines += [f"::: casadi_hbm.{name}", ""]
    for mod, title, names in EXTRA:
        module = _import(f"casadi_hbm.{mod}")
        lines += [f"## {title}", "", f"Module `casadi_hbm.{mod}` (not exported from the "
                  f"package; used by the `casadi-hbm` commands): {_first_line(module)}", ""]
        lines += [f"::: casadi_hbm.{mod}.{n}\n" for n in names if hasattr(module, n)]
    return "\n".join(lines)


# -- tables of the outputs page -----------------------------------------------------------------
def verification_table(docs: Path) -> str:
    import json
    d = json.loads((docs / "verification" / "summary.json").read_text(encoding="utf-8"))
    rows = ["| HBM setting | largest \\|error\\| over the points | mean \\|error\\| |",
            "|---|---|---|"]
    for c in d["configs"]:
        rows.append(f"| Nh = {c['nh']}, Nt = {c['nt']} | {100 * c['max_abs_rel_err']:.2f} % | "
                    f"{100 * c['mean_abs_rel_err']:.2f} % |")
    steps = max(d["steps_per_period"])
    return "\n".join(rows + [
        "", f"The error is HBM over time integration minus one, the time integration at {steps} "
        f"steps per period (its own estimated error at most {100 * d['max_time_err_est']:.2f} %)."
        f" The smallest Nh within {100 * d['threshold']:.1f} % at every point is "
        f"**Nh = {d['smallest_nh_within_threshold_from_on']}**: the stick-slip transitions excite "
        "the stiff root-disk modes, and the error settles only once those harmonics are kept."])


def robustness_table(docs: Path) -> str:
    import csv
    with open(docs / "robustness" / "robustness.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    done = [r for r in rows if r["status"] == "completed"]
    pts = sorted(int(r["n_points"]) for r in rows)
    newton = sorted(float(r["newton_per_point"]) for r in rows)
    return "\n".join([
        "| runs | traced the whole range | points per run | median Newton iterations per point |",
        "|---|---|---|---|",
        f"| {len(rows)} | {len(done)} | {pts[0]}-{pts[-1]} | {newton[len(newton) // 2]:.1f} |"])


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri == "outputs.md":
        docs = Path(config["docs_dir"])
        for marker, make in (("<!-- verification-table -->", verification_table),
                             ("<!-- robustness-table -->", robustness_table)):
            if marker not in markdown:
                raise ValueError(f"outputs.md lost its marker {marker}")
            markdown = markdown.replace(marker, make(docs))
    return markdown


# -- hooks ------------------------------------------------------------------------------------
def on_files(files, config):
    os.environ.setdefault("COLUMNS", "100")          # usage lines wrap the same on any terminal
    for uri, make in (("reference/cli.md", cli_page), ("reference/api.md", api_page)):
        files.append(File.generated(config, uri, content=make()))
    return files


_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|attr|data|mod|obj|exc):(?=<code>)")


def on_page_content(html, page, config, files):
    """Drop the reStructuredText role prefixes (``:func:`x```) that some docstrings carry:
    Markdown renders the name as code, the prefix would stay as literal text."""
    return _ROLE.sub("", html)
