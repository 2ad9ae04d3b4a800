#!/usr/bin/env python3
"""Instructions executed a function, from QEMU's "-d in_asm,exec,nochain" log.

Reads the log on stdin: each translated block ("IN:" and its instruction
lines, then the "Trace" line of its first run) and every later run of it
("Trace" lines; -d nochain makes QEMU log each one). Counts the instructions
of every run at their guest addresses, assigns them to the image's function
symbols (arm-none-eabi-nm) and prints the functions whose name matches
--match (a regular expression), most instructions first, each divided by
--per (the number of calls measured).
"""
import argparse
import bisect
import collections
import re
import subprocess
import sys


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", required=True)
    parser.add_argument("--match", default="planecal::", help="a regular expression the names to show contain")
    parser.add_argument("--per", type=float, default=1.0, help="divide the counts by this")
    parser.add_argument("--top", type=int, default=20)
    args = parser.parse_args()

    trace = re.compile(r"Trace \d+: (0x[0-9a-f]+) ")
    blocks = {}  # host address of a translated block -> its guest instruction addresses
    runs = collections.Counter()
    pending = None
    for line in sys.stdin:
        if line.startswith("IN:"):
            pending = []
        elif pending is not None and line.startswith("0x"):
            pending.append(int(line.split(":", 1)[0], 16))
        elif line.startswith("Trace"):
            match = trace.match(line)
            if match is None:
                continue
            if pending is not None:
                blocks[match.group(1)] = pending
                pending = None
            runs[match.group(1)] += 1
    executed = collections.Counter()
    for block, count in runs.items():
        for address in blocks.get(block, ()):
            executed[address] += count

    symbols = []
    nm = subprocess.run(["arm-none-eabi-nm", "-C", "-n", "-S", args.image], capture_output=True, text=True,
                        check=True).stdout
    for line in nm.splitlines():
        parts = line.split(None, 3)
        if len(parts) == 4 and parts[2] in "tTwW":
            symbols.append((int(parts[0], 16) & ~1, int(parts[1], 16), parts[3]))
    symbols.sort()
    starts = [s[0] for s in symbols]
    per_function = collections.Counter()
    for address, count in executed.items():
        i = bisect.bisect_right(starts, address) - 1
        inside = i >= 0 and address < symbols[i][0] + symbols[i][1]
        per_function[symbols[i][2] if inside else "?"] += count
    wanted = re.compile(args.match)
    shown = [(n, c) for n, c in per_function.items() if wanted.search(n)]
    total = sum(c for _, c in shown)
    print(f"{total / args.per:12,.0f}  all functions matching '{args.match}'")
    for name, count in sorted(shown, key=lambda nc: -nc[1])[:args.top]:
        print(f"{count / args.per:12,.0f}  {name[:140]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
