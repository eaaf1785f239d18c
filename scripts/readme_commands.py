"""Run the README's first-run command list verbatim, top to bottom, in an empty folder.

The list is the fenced ``bash`` block right after the ``<!-- first-run commands -->`` marker
in README.md; every line that is not blank or a comment is one command, run by bash as
written (so the README and this test cannot drift apart). The wheel smoke test runs it
after ``pip install needlesim[all]`` (scripts/wheel_smoke.sh); tests/test_readme_commands.py
checks that every line parses.

    python scripts/readme_commands.py [--readme README.md] [--folder DIR] [--list]

Exit code 0 when every command exited 0; else 1, naming the first command that failed.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MARKER = "<!-- first-run commands -->"
README = Path(__file__).resolve().parents[1] / "README.md"


def readme_commands(readme: Path = README) -> list[str]:
    """The command lines of the first-run block of ``readme`` (comments and blanks dropped)."""
    text = readme.read_text(encoding="utf-8")
    if MARKER not in text:
        raise ValueError(f"{readme} has no {MARKER} marker")
    match = re.search(r"```bash\n(.*?)```", text[text.index(MARKER):], re.S)
    if match is None:
        raise ValueError(f"{readme}: no ```bash block after {MARKER}")
    lines = [line.strip() for line in match.group(1).splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def run_commands(commands: list[str], folder: Path) -> int:
    """Run ``commands`` in ``folder`` one by one with bash; 0 when all exit 0, else 1."""
    total = time.perf_counter()
    for number, command in enumerate(commands, 1):
        print(f"== readme [{number}/{len(commands)}] $ {command}", flush=True)
        began = time.perf_counter()
        code = subprocess.run(["bash", "-c", command], cwd=folder, stdin=subprocess.DEVNULL).returncode
        print(f"== readme [{number}/{len(commands)}] exit {code} in {time.perf_counter() - began:.1f} s", flush=True)
        if code != 0:
            print(f"README command {number} failed (exit {code}): {command}", file=sys.stderr)
            return 1
    print(f"== readme: all {len(commands)} commands passed in {time.perf_counter() - total:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--readme", type=Path, default=README, help="README to read (default: the checkout's)")
    parser.add_argument("--folder", type=Path, default=None, help="empty folder to run in (default: a new temporary one)")
    parser.add_argument("--list", action="store_true", help="only print the commands")
    args = parser.parse_args(argv)
    commands = readme_commands(args.readme)
    if args.list:
        print("\n".join(commands))
        return 0
    if args.folder is None:
        return run_commands(commands, Path(tempfile.mkdtemp(prefix="needlesim-readme-")))
    args.folder.mkdir(parents=True, exist_ok=True)
    if any(args.folder.iterdir()):
        parser.error(f"--folder {args.folder} is not empty")
    return run_commands(commands, args.folder)


if __name__ == "__main__":
    raise SystemExit(main())
