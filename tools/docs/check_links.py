#!/usr/bin/env python3
"""Checks the repository's Markdown links (python3 standard library only).

For every *.md file (outside target/, vendor/, node_modules/ and .git/):
every relative link `[text](path)`, `![alt](path)`, `[text](path#anchor)`,
`[text](#anchor)` and reference definition `[id]: path` must name an
existing file or directory, and every `#anchor` into a Markdown file must
match one of its headings by GitHub's rules (lowercase; spaces become '-';
characters other than letters, digits, marks, '-' and '_' are dropped; a
repeated heading gets -1, -2, …; headings in fenced code blocks do not
count; explicit `<a name="…">` / `id="…"` anchors count too). Links inside
code spans and fenced blocks are not links. External links (http, https,
mailto, …) are not checked.

It also checks that every `cargo test …` command in a fenced block of
README.md is run, as written, by .ci/run (the README's commands are the
ones the tests run).

    python3 tools/docs/check_links.py [ROOT]

Exit status 0 when everything resolves; 1 with one line per broken link.
"""

import os
import re
import sys
import unicodedata
from urllib.parse import unquote

SKIP_DIRS = {"target", "vendor", "node_modules", ".git"}

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)[ \t]*#*[ \t]*$")
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*(<[^>]*>|[^()\s]*(?:\([^()\s]*\)[^()\s]*)*)(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)")
REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
HTML_ANCHOR = re.compile(r"<a\s[^>]*\b(?:name|id)\s*=\s*[\"']([^\"']+)[\"']", re.I)
CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.S)
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def markdown_files(root):
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS)
        for name in sorted(filenames):
            if name.endswith(".md"):
                yield os.path.join(dirpath, name)


def lines_outside_fences(text):
    """(line number, line) for every line not inside a fenced code block."""
    fence = None
    for number, line in enumerate(text.split("\n"), 1):
        m = FENCE.match(line)
        if fence is None:
            if m:
                fence = m.group(1)
                continue
            yield number, line
        elif m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) \
                and line.strip() == m.group(1):
            fence = None


def heading_text(raw):
    """A heading's text as GitHub renders it, before slugging."""
    parts = []
    last = 0
    for m in CODE_SPAN.finditer(raw):
        parts.append(plain_text(raw[last:m.start()]))
        parts.append(m.group(2))  # code: as written
        last = m.end()
    parts.append(plain_text(raw[last:]))
    return "".join(parts).strip()


def plain_text(text):
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    return re.sub(r"(\*\*|__|\*|_(?=\W)|(?<=\W)_|~~)", "", " " + text + " ")[1:-1]


def slug(text):
    out = []
    for ch in text.lower():
        if ch in "-_ " or unicodedata.category(ch)[0] in "LNM":
            out.append("-" if ch == " " else ch)
    return "".join(out)


def anchors(path, cache={}):
    if path not in cache:
        with open(path, encoding="utf-8") as f:
            text = f.read()
        seen = {}
        found = set()
        for _, line in lines_outside_fences(text):
            m = HEADING.match(line)
            if m:
                base = slug(heading_text(m.group(2)))
                n = seen.get(base, 0)
                found.add(base if n == 0 else f"{base}-{n}")
                seen[base] = n + 1
            for a in HTML_ANCHOR.findall(line):
                found.add(a)
        cache[path] = found
    return cache[path]


def links(text):
    """(line number, target) of every link outside code."""
    for number, line in lines_outside_fences(text):
        stripped = CODE_SPAN.sub(lambda m: " " * len(m.group(0)), line)
        for m in INLINE_LINK.finditer(stripped):
            target = m.group(1)
            if target.startswith("<") and target.endswith(">"):
                target = target[1:-1]
            yield number, target
        m = REF_DEF.match(stripped)
        if m:
            yield number, m.group(1).strip("<>")


def check(root):
    problems = []
    for md in markdown_files(root):
        rel_md = os.path.relpath(md, root)
        with open(md, encoding="utf-8") as f:
            text = f.read()
        for number, target in links(text):
            if not target or SCHEME.match(target) or target.startswith("//"):
                continue
            path, _, anchor = target.partition("#")
            path = unquote(path)
            anchor = unquote(anchor)
            if path:
                if path.startswith("/"):
                    dest = os.path.join(root, path.lstrip("/"))
                else:
                    dest = os.path.normpath(os.path.join(os.path.dirname(md), path))
                if not os.path.exists(dest):
                    problems.append(f"{rel_md}:{number}: {target}: no such file")
                    continue
            else:
                dest = md
            if anchor and dest.endswith(".md") and os.path.isfile(dest):
                if anchor not in anchors(dest):
                    problems.append(f"{rel_md}:{number}: {target}: no heading #{anchor} in "
                                    f"{os.path.relpath(dest, root)}")
    return problems


def check_readme_commands(root):
    """Every `cargo test` command of README.md's fenced blocks is run by .ci/run."""
    readme = os.path.join(root, "README.md")
    ci = os.path.join(root, ".ci", "run")
    if not (os.path.isfile(readme) and os.path.isfile(ci)):
        return []
    with open(readme, encoding="utf-8") as f:
        text = f.read()
    with open(ci, encoding="utf-8") as f:
        # Each line's command, without its redirections and pipes.
        ci_commands = {re.split(r"\s+(?:\d?>|\||&&|;)", l.strip())[0]
                       for l in f if l.strip() and not l.lstrip().startswith("#")}
    problems = []
    inside = None
    for number, line in enumerate(text.split("\n"), 1):
        m = FENCE.match(line)
        if m:
            inside = None if inside else m.group(1)
            continue
        command = line.strip()
        if inside and command.startswith("cargo test"):
            if command not in ci_commands:
                problems.append(f"README.md:{number}: `{command}` is not what .ci/run runs")
    return problems


def main():
    root = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else
                           os.path.join(os.path.dirname(__file__), "..", ".."))
    problems = check(root) + check_readme_commands(root)
    for p in problems:
        print(p)
    if problems:
        print(f"{len(problems)} broken link(s) or command(s)", file=sys.stderr)
        return 1
    print("all relative links, anchors and README test commands resolve")
    return 0


if __name__ == "__main__":
    sys.exit(main())
