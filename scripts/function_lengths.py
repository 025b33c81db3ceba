#!/usr/bin/env python3
"""Lists the C++ functions longer than a limit (docs/CONVENTIONS.md: functions under ~150 lines).

Usage: scripts/function_lengths.py [--max N] [PATH ...]
  --max N   report functions of more than N lines (default 150); --max 0 lists every function
  PATH      files or folders to scan (default: */src, */include, cli, bench and tests of the repository)
Prints "LINES FILE:LINE HEADER", longest first; exits 1 when it printed any.

A heuristic, not a parser: a function is a line at column 0 that opens a parenthesis (not a
declaration, a preprocessor line or a type), through the line where its braces close. Comments
and string literals (raw strings included) are blanked before the braces are counted.
"""
import argparse
import pathlib
import re
import signal
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOT_A_FUNCTION = re.compile(r"(#|//|namespace|struct|class|enum|using|typedef|static_assert|return|template\s*<[^>]*>\s*$)")
RAW_STRING = re.compile(r'(?<![A-Za-z0-9_])(?:u8|u|U|L)?R"([^()\\\s]{0,16})\(')


def blank(text):
    return re.sub(r"[^\n]", " ", text)


def strip_literals(src):
    """src with comments and string / character literals blanked, line breaks kept."""
    out, i, n = [], 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
        elif src.startswith("/*", i):
            j = src.find("*/", i + 2)
            j = n if j < 0 else j + 2
        elif c in "RuUL" and (m := RAW_STRING.match(src, i)):
            end = src.find(")" + m.group(1) + '"', m.end())
            j = n if end < 0 else end + len(m.group(1)) + 2
        elif c == '"' or (c == "'" and not (i > 0 and src[i - 1].isdigit())):  # 1'000: a digit separator
            j = i + 1
            while j < n and src[j] != c and src[j] != "\n":
                j += 2 if src[j] == "\\" else 1
            j = min(n, j + 1)
        else:
            out.append(c)
            i += 1
            continue
        out.append(blank(src[i:j]))
        i = j
    return "".join(out)


def functions(path):
    """(lines, first line number, header) of each column-0 function in the file."""
    original = path.read_text(errors="replace").split("\n")
    code = strip_literals("\n".join(original)).split("\n")
    i = 0
    while i < len(code):
        line = code[i]
        if line and not line[0].isspace() and "(" in line and not NOT_A_FUNCTION.match(line) \
                and not line.rstrip().endswith(";"):
            j = i
            while j < len(code) and not code[j].rstrip().endswith("{") and not code[j].rstrip().endswith(";"):
                j += 1
            if j < len(code) and code[j].rstrip().endswith("{"):
                depth, e = 0, j
                while e < len(code):
                    depth += code[e].count("{") - code[e].count("}")
                    if depth <= 0:
                        break
                    e += 1
                yield e - i + 1, i + 1, original[i]
                i = e + 1
                continue
        i += 1


def sources(paths):
    if not paths:
        found = []
        for pattern in ("*/src/*.cpp", "cli/*.cpp", "bench/*.cpp", "tests/*.cpp", "*/include/skyshade/**/*.hpp"):
            found += sorted(ROOT.glob(pattern))
        return found
    found = []
    for p in map(pathlib.Path, paths):
        found += sorted(q for q in p.rglob("*") if q.suffix in (".cpp", ".hpp", ".h", ".cc")) if p.is_dir() else [p]
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max", type=int, default=150, help="report functions of more than N lines (default 150)")
    ap.add_argument("paths", nargs="*", help="files or folders (default: the repository's C++ sources)")
    args = ap.parse_args()
    long = []
    for f in sources(args.paths):
        shown = f.resolve().relative_to(ROOT) if f.resolve().is_relative_to(ROOT) else f
        long += [(n, f"{shown}:{at}", head[:90]) for n, at, head in functions(f) if n > args.max]
    for n, where, head in sorted(long, key=lambda r: -r[0]):
        print(n, where, head)
    return 1 if long else 0


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # quiet when piped into head
    sys.exit(main())
