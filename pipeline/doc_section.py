#!/usr/bin/env python3
"""Replaces one `## Title` section of a Markdown file with the text on stdin (or appends it).

  doc_section.py FILE "Title" < section.md

The section runs from its `## Title` heading to the next `## ` heading (or the end). The text on
stdin is the whole new section, its heading included. The file is written to a temporary name
and renamed, so a failed run leaves the old file.
"""

import os
import re
import sys


def replace_section(path, title, section, before=None):
    """Replaces the `## title` section of the Markdown file at `path` with `section` (its heading
    included); a file without one gets it before the `## before` heading when there is one,
    else at the end. Written to a temporary name, then renamed."""
    section = section.rstrip("\n") + "\n"
    old = open(path, encoding="utf-8").read() if os.path.exists(path) else "# Benchmarks\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(old):
        text = pattern.sub(lambda _: section + "\n", old, count=1)
    elif before and f"\n## {before}\n" in old:
        text = old.replace(f"\n## {before}\n", f"\n{section}\n## {before}\n", 1)
    else:
        text = old.rstrip("\n") + "\n\n" + section
    text = text.rstrip("\n") + "\n"
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    path, title = sys.argv[1], sys.argv[2]
    new = sys.stdin.read()
    if not new.startswith(f"## {title}\n"):
        raise SystemExit(f"doc_section.py: the text must start with '## {title}'")
    replace_section(path, title, new)


if __name__ == "__main__":
    main()
