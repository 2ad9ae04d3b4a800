#!/usr/bin/env python3
"""Worst-case stack of planecal's public entry points, from GCC's call graph.

Reads the .ci files that -fcallgraph-info=su writes beside each object of
lib/ (every function's own static frame and its calls), sums frames along the
deepest call chain from each public entry point and prints a table. Fails
(exit 1) on recursion, on a frame of dynamic size, or when --budget is given
and an entry point exceeds it.

Not in the graph, and so stated beside each figure: calls through a pointer
(the HAL's and the observer's virtual functions: add the implementation's
own stack) and the toolchain's leaf routines (libgcc soft-float, memcpy,
memset, sqrt), for which a fixed allowance (--leaf-allowance) is added.
"""
import argparse
import glob
import os
import re
import sys

NODE = re.compile(r'^node: \{ title: "([^"]*)" label: "([^"]*)"')
EDGE = re.compile(r'^edge: \{ sourcename: "([^"]*)" targetname: "([^"]*)"')
# Private members the table leaves out (they are inside the entry points).
PRIVATE = ["ResolvePending", "Accept", "CloseCapture", "Count", "Report", "Bracket", "Newest", "TranslationStep"]
BYTES = re.compile(r'\\n(\d+) bytes \((static|dynamic[^)]*)\)')


def symbol(title):
    """The symbol of a node: GCC prefixes functions defined in the file with its path."""
    return title.rsplit(":", 1)[-1]


def load(paths):
    frame, label, kind, calls = {}, {}, {}, {}
    for path in paths:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                m = NODE.match(line)
                if m:
                    title, text = symbol(m.group(1)), m.group(2)
                    b = BYTES.search(text)
                    if b:
                        frame[title] = max(frame.get(title, 0), int(b.group(1)))
                        kind[title] = b.group(2)
                        label[title] = text.split("\\n")[0]
                    continue
                m = EDGE.match(line)
                if m:
                    calls.setdefault(symbol(m.group(1)), set()).add(symbol(m.group(2)))
    return frame, label, kind, calls


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("build_dir", help="a Cortex-M build directory (build/cortex-m4f)")
    ap.add_argument("--ci", nargs="+", default=[],
                    help="read these .ci files instead of the build's (an -flto link's own, which GCC "
                         "writes for each partition when the link is given -fcallgraph-info=su)")
    ap.add_argument("--budget", type=int, default=0, help="fail when an entry point needs more bytes")
    ap.add_argument("--leaf-allowance", type=int, default=64,
                    help="bytes added for each chain that ends in a toolchain routine")
    ap.add_argument("--all", action="store_true", help="list every global function, not only the API")
    ap.add_argument("--root", action="append", default=[],
                    help="list the deepest chain from this symbol instead of the API's (repeatable; for an "
                         "-flto link, where the API is inlined into the firmware's own functions)")
    args = ap.parse_args()

    paths = list(args.ci)
    for target in ("planecal_math", "planecal") if not paths else ():
        paths += glob.glob(os.path.join(args.build_dir, "lib", "CMakeFiles", target + ".dir", "**", "*.ci"),
                           recursive=True)
    if not paths:
        sys.exit("no .ci files under %s/lib: build the preset first" % args.build_dir)
    frame, label, kind, calls = load(paths)

    errors = []
    for t, k in kind.items():
        if k != "static":
            errors.append("dynamic frame (%s): %s" % (k, label[t]))

    memo = {}

    def worst(t, path):
        """(bytes, chain, indirect?, leaf?) of the deepest chain from t."""
        if t in memo:
            return memo[t]
        if t in path:
            errors.append("recursion: " + " -> ".join(label.get(p, p) for p in path + [t]))
            return (0, [], False, False)
        if t == "__indirect_call":
            return (0, [], True, False)
        if t not in frame:  # a toolchain routine
            return (args.leaf_allowance, [t], False, True)
        best = (0, [], False, False)
        indirect = leaf = False
        for c in sorted(calls.get(t, ())):
            r = worst(c, path + [t])
            indirect |= r[2]
            leaf |= r[3]
            if r[0] > best[0]:
                best = r
        result = (frame[t] + best[0], [t] + best[1], indirect, leaf)
        memo[t] = result
        return result

    # Public entry points: global planecal functions outside the internal
    # namespaces, and the C API.
    def public(t):
        name = label[t]
        if "anonymous" in name or "::detail::" in name or "lambda" in name:
            return False
        if args.all:
            return True
        if re.search(r"::(%s)\(" % "|".join(PRIVATE), name):
            return False
        return re.search(r"planecal::(Engine|Session|RecordStore)(<S>)?::[A-Z]\w*\(|"
                         r"planecal::(FitLine\w*|EncodeRecord|DecodeRecord|Crc32)\(|"
                         r"\bplanecal_\w+\(", name) is not None

    rows = []
    for t in frame:
        if (t in args.root) if args.root else public(t):
            b, chain, indirect, leaf = worst(t, [])
            rows.append((b, label[t], indirect, chain))
    rows.sort(key=lambda r: (-r[0], r[1]))

    print("%8s  %s" % ("bytes", "entry point (worst chain's next frames; + HAL: plus the virtual callee's stack)"))
    for b, name, indirect, chain in rows:
        short = name.split("(")[0].split(" ")[-1].replace("planecal::", "").replace("<S>", "") + "()"
        scalar = re.search(r"\[with S = (\w+)\]", name)
        if scalar:
            short += " <" + scalar.group(1) + ">"
        print("%8d  %s%s" % (b, short, "  + HAL" if indirect else ""))
        over = args.budget and b > args.budget
        if over:
            errors.append("%s needs %d bytes, budget %d" % (short, b, args.budget))
    missing = [r for r in args.root if r not in frame]
    if missing:
        errors.append("no such function in the call graph: " + ", ".join(missing))
    if errors:
        for e in sorted(set(errors)):
            print("stack_bound: " + e, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
