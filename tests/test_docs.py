"""The documentation (mkdocs.yml, docs/): it builds with warnings as errors, its references cover
the parser and ``__all__``, and every code block of its pages runs.

How the pages' code is run, as a user would run it:

- the ``python`` blocks of a page, concatenated in order, go to a fresh ``python -W error -``
  (standard input, as pasted into an interpreter) in an empty working folder with
  ``MPLBACKEND=Agg``;
- a ``python`` block whose first line is ``# file: NAME.py`` is a script: it is written to
  NAME.py and run as ``python NAME.py`` after the page's other blocks (so a process pool's
  ``if __name__ == "__main__":`` guard is really exercised); a script that imports
  ``distributed`` runs in its own test, skipped when Dask is not installed;
- a ``toml`` block whose first line is ``# NAME.toml`` is written to NAME.toml;
- every ``casadi-hbm ...`` line of a ``bash`` block on any page must parse
  (``build_parser().parse_args``); the cheap ones listed in ``RUN`` are run by the installed
  console script in the page's folder after its Python code, and the files they name with
  ``--csv``/``--save``/``--plot`` must exist.
"""
from __future__ import annotations

import importlib.util
from html import escape as html_escape
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import casadi_hbm
from casadi_hbm.cli import build_parser

try:
    import tomllib
except ModuleNotFoundError:                      # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(ROOT / ".ci"))
import readme_commands  # noqa: E402

PAGES = ["index.md", "getting-started.md", "model.md", "design-notes.md", "contact-laws.md",
         "nonlinear-modes.md", "tutorials/reproduce.md",
         "tutorials/own-system.md", "tutorials/mistuning.md", "tutorials/optimal-load.md"]
"""The hand-written pages (summary.md is an output of `casadi-hbm reproduce`)."""

RUN = {
    "getting-started.md": ["casadi-hbm frf --n0 600 --csv frf_600.csv --plot frf_600.png"],
    "tutorials/reproduce.md": ["casadi-hbm modes --nd 1"],
    "tutorials/mistuning.md": ["casadi-hbm study mistuning.toml --workers 2 --out out/mistuning"],
    "tutorials/optimal-load.md": ["casadi-hbm optimize-load --nh 3 --nt 64 --eps 0.1 --json"],
    "nonlinear-modes.md": ["casadi-hbm nma --plot nma.png"],
}
"""Shell commands of the pages that are cheap enough to run (seconds); the others are parsed."""

RESUMES = {"casadi-hbm study mistuning.toml --workers 2 --out out/mistuning": "out/mistuning"}
"""Commands the page says compute nothing, as every case in that study folder is finished (by
study_pool.py): its finished-case records must stay untouched."""

FENCE = re.compile(r"^```(\w+)[^\n]*\n(.*?)^```", re.M | re.S)
HAS_DASK = importlib.util.find_spec("distributed") is not None


def _blocks(page, lang):
    text = (DOCS / page).read_text(encoding="utf-8")
    return [code for kind, code in FENCE.findall(text) if kind == lang]


def _file_name(code, ext):
    first = code.splitlines()[0] if code.strip() else ""
    m = re.fullmatch(r"#\s*(?:file:\s*)?([\w.-]+\." + ext + r")\s*", first)
    return m.group(1) if m else None


def _commands(page):
    out = []
    for code in _blocks(page, "bash"):
        for line in code.splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] == "casadi-hbm":
                out.append(" ".join(words))
    return out


def _env():
    return os.environ | {"MPLBACKEND": "Agg"}


def _python(args, cwd, stdin=None, timeout=600):
    p = subprocess.run([sys.executable, "-W", "error", *args], input=stdin, cwd=cwd,
                       env=_env(), capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{args}: exit {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}"
    return p


# -- the build ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                        str(ROOT / "mkdocs.yml"), "-d", str(out)], cwd=ROOT, env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "WARNING" not in p.stderr, p.stderr
    return out


def test_docs_build_strict(site):
    for page in PAGES + ["summary.md", "outputs.md", "reference/cli.md", "reference/api.md"]:
        assert (site / page.replace(".md", ".html")).is_file(), page
    for fig in ("fig2_harmonics.png", "fig3_normal_load.png", "fig4_fluctuation.png",
                "verification/summary.json", "robustness/robustness.csv"):
        assert (site / fig).is_file(), fig
    assert not (site / "_hooks").exists()


def test_cli_reference_covers_the_parser(site):
    html = (site / "reference/cli.html").read_text(encoding="utf-8")
    subs = next(a for a in build_parser()._actions if hasattr(a, "_choices_actions"))
    for name, sub in subs.choices.items():
        assert f"<code>casadi-hbm {name}</code>" in html, name
        for a in sub._actions:
            for opt in a.option_strings:
                if opt not in ("-h", "--help"):
                    assert f"<code>{opt}</code>" in html, f"{name} {opt}"
            if a.help and "<" in a.help:     # help text is text, not HTML: <x> stays visible
                assert html_escape(" ".join(a.help.split()), quote=False) in html, a.help


def test_api_reference_covers_all(site):
    html = (site / "reference/api.html").read_text(encoding="utf-8")
    for name in casadi_hbm.__all__:
        assert f'id="casadi_hbm.{name}"' in html, name


def test_outputs_page_numbers_come_from_the_files(site):
    import json
    html = (site / "outputs.html").read_text(encoding="utf-8")
    d = json.loads((DOCS / "verification/summary.json").read_text(encoding="utf-8"))
    for c in d["configs"]:
        assert f"Nh = {c['nh']}, Nt = {c['nt']}" in html
        assert f"{100 * c['max_abs_rel_err']:.2f} %" in html
    assert "-table -->" not in html


# -- the pages' code ------------------------------------------------------------------------------
def _script_blocks(page):
    return [(name, code) for code in _blocks(page, "python")
            if (name := _file_name(code, "py"))]


def _needs_dask(code):
    return re.search(r"^\s*(import|from) distributed\b", code, re.M) is not None


def _finished_cases(study_dir):
    return sorted((f.name, f.stat().st_mtime_ns) for f in (study_dir / "cases").glob("*.json"))


@pytest.fixture(scope="module")
def run_page(tmp_path_factory):
    done = {}

    def run(page):
        if page in done:
            return done[page]
        cwd = tmp_path_factory.mktemp(Path(page).stem)
        for code in _blocks(page, "toml"):
            name = _file_name(code, "toml")
            if name:
                (cwd / name).write_text(code, encoding="utf-8")
        inline = [c for c in _blocks(page, "python") if not _file_name(c, "py")]
        if inline:
            _python(["-"], cwd, stdin="\n".join(inline))
        for name, code in _script_blocks(page):
            (cwd / name).write_text(code, encoding="utf-8")
            if not _needs_dask(code):
                _python([name], cwd)
        exe = shutil.which("casadi-hbm")
        assert exe, "the console script casadi-hbm is not installed"
        for cmd in RUN.get(page, []):
            assert cmd in _commands(page), f"{cmd!r} is no longer on {page}"
            finished = _finished_cases(cwd / RESUMES[cmd]) if cmd in RESUMES else None
            if cmd in RESUMES:
                assert finished, f"{cmd}: no finished cases to resume in {RESUMES[cmd]}"
            p = subprocess.run([exe, *shlex.split(cmd)[1:]], cwd=cwd, env=_env(),
                               capture_output=True, text=True, timeout=600)
            assert p.returncode == 0, f"{cmd}: exit {p.returncode}\n{p.stdout}\n{p.stderr}"
            assert "Traceback" not in p.stderr
            if cmd in RESUMES:
                assert _finished_cases(cwd / RESUMES[cmd]) == finished, f"{cmd} recomputed cases"
            words = shlex.split(cmd)
            for opt in ("--csv", "--save", "--plot"):
                if opt in words:
                    out = cwd / words[words.index(opt) + 1]
                    assert out.is_file() and out.stat().st_size > 0, f"{cmd}: no {out.name}"
        done[page] = cwd
        return cwd

    return run


@pytest.mark.parametrize("page", PAGES)
@pytest.mark.slow
def test_page_code_runs(page, run_page):
    run_page(page)


@pytest.mark.slow
def test_mistuning_study_on_dask(run_page):
    pytest.importorskip("distributed")
    page = "tutorials/mistuning.md"
    scripts = [(n, c) for n, c in _script_blocks(page) if _needs_dask(c)]
    assert scripts, f"{page} has no Dask script"
    cwd = run_page(page)                       # the process-pool run it compares with
    for name, _ in scripts:
        p = _python([name], cwd)
        assert "same table as the process pool: True" in p.stdout, p.stdout


@pytest.mark.parametrize("page", PAGES)
def test_shell_commands_parse(page):
    parser = build_parser()
    for cmd in _commands(page):
        try:
            parser.parse_args(shlex.split(cmd)[1:])
        except SystemExit as e:
            pytest.fail(f"{page}: `{cmd}` does not parse (exit {e.code})")


def test_the_pages_quote_the_quick_start_as_the_readme():
    cmds, _ = readme_commands.quick_start((ROOT / "README.md").read_text(encoding="utf-8"))
    blocks = [b.strip().splitlines() for b in _blocks("getting-started.md", "bash")]
    assert cmds in blocks


def test_model_page_quotes_computed_frequencies():
    text = (DOCS / "model.md").read_text(encoding="utf-8")
    m = casadi_hbm.BladedDisk().modes()
    assert f"**{m['frictionless_hz'][1]:.2f} Hz\nfrictionless**" in text \
        or f"**{m['frictionless_hz'][1]:.2f} Hz frictionless**" in text
    assert f"**{m['bonded_hz'][1]:.2f} Hz bonded**" in text


# -- the repository's metadata ------------------------------------------------------------------
def test_readme_points_at_the_docs_not_at_a_missing_model_md():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert PRIVATE_BRIEFS[0] not in readme
    assert "mkdocs serve" in readme
    for target in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / target).exists(), target


PRIVATE_BRIEFS = ("MODEL" + ".md", "CASADI" + "_NOTES")
"""The developers' briefs, which are not in the repository: nothing may cite them (the docs'
own pages are docs/model.md and docs/design-notes.md)."""


def test_no_file_cites_the_developers_private_briefs():
    files = [ROOT / "README.md", ROOT / "mkdocs.yml", *sorted((ROOT / "casadi_hbm").glob("*.py")),
             *sorted((ROOT / "tests").glob("*.py")), *sorted(DOCS.rglob("*.md")),
             *sorted(DOCS.rglob("*.py")), *sorted(DOCS.rglob("*.json")),
             *sorted((ROOT / "benchmarks").glob("*.py")), *sorted((ROOT / "benchmarks").glob("*.md")),
             *sorted((ROOT / "studies").rglob("*.py")), *sorted((ROOT / "studies").rglob("*.toml"))]
    for f in files:
        text = f.read_text(encoding="utf-8")
        for name in PRIVATE_BRIEFS:
            assert name not in text, f"{f.relative_to(ROOT)} cites {name}, which is not in the repository"
    for f in sorted((ROOT / "casadi_hbm").glob("*.py")):
        for target in re.findall(r"\b(docs/[\w./-]+\.md)\b", f.read_text(encoding="utf-8")):
            assert (ROOT / target).is_file(), f"{f.name} cites {target}, which does not exist"


def test_license_matches_the_metadata():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    project = meta["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    lic = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert lic.startswith("MIT License")
    assert "Copyright (c) 2026 The casadi_hbm developers" in lic
    assert any(a.get("name") == "The casadi_hbm developers" for a in project["authors"])
    assert set(project["urls"]) == {"Homepage", "Documentation", "Repository", "Issues"}
    assert any(r.startswith("setuptools>=77") for r in meta["build-system"]["requires"])
    extras = " ".join(project["optional-dependencies"]["test"])
    for tool in ("mkdocs", "mkdocstrings"):
        assert tool in extras, f"the docs build needs {tool} in the test extra"
