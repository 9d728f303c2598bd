"""The README's quick start, read as a user reads it.

``readme_commands.py README.md`` prints the quick start's commands, one per line.
``readme_commands.py --check-outputs README.md DIR`` checks that command 1, run in DIR, wrote
what the paragraph under the quick start says: the folder in backticks, the files named in
backticks, and at least one file of every kind it names in parentheses (PNG, CSV, JSON).
"""
import re
import sys
from pathlib import Path


def quick_start(readme: str):
    m = re.search(r"^## Quick start\s*\n```bash\n(.*?)```\s*\n(.*?)(?:\n\n|\Z)", readme, re.S | re.M)
    if m is None:
        raise SystemExit("README.md has no '## Quick start' bash block")
    cmds = [c for c in m.group(1).splitlines() if c.strip()]
    return cmds, m.group(2)


def check_outputs(readme: str, top: Path) -> int:
    _, para = quick_start(readme)
    para = " ".join(para.split())
    folders = re.findall(r"`([\w./-]+/)`", para)
    if not folders:
        print("quickstart: the README names no output folder for command 1")
        return 1
    out = top / folders[0]
    files = re.findall(r"`([\w.-]+\.\w+)`", para)
    kinds = {k.lower() for group in re.findall(r"\(([A-Z/]+)\)", para) for k in group.split("/")}
    bad = []
    if not out.is_dir():
        bad.append(f"{folders[0]} is not a folder")
    for f in files:
        p = out / f
        if not p.is_file() or p.stat().st_size == 0:
            bad.append(f"{folders[0]}{f} is missing or empty")
    for k in sorted(kinds):
        if not any(p.stat().st_size > 0 for p in out.glob(f"*.{k}")):
            bad.append(f"no non-empty .{k} file in {folders[0]}")
    for b in bad:
        print(f"quickstart: {b}")
    if not bad:
        print(f"quickstart: {folders[0]} holds {', '.join(files)} and "
              f"{', '.join('.' + k for k in sorted(kinds))} files, as the README says")
    return 1 if bad else 0


if __name__ == "__main__":
    if sys.argv[1] == "--check-outputs":
        raise SystemExit(check_outputs(Path(sys.argv[2]).read_text(encoding="utf-8"),
                                       Path(sys.argv[3])))
    print("\n".join(quick_start(Path(sys.argv[1]).read_text(encoding="utf-8"))[0]))
