#!/usr/bin/env python3
"""Runs the target benchmark image under QEMU with instruction counting and
checks its counts against the budgets (scripts/target-bench-budgets.json)
and its digests against those stored there.

The image (tests/bench/target_bench.cc) prints "bench <scalar> <name> <size>
<value>" lines, and "digest <scalar> <name> <size> <hex>" lines: a hash of
the bench fits' results, which a change meant to keep them to the bit
keeps. With -icount shift=0 QEMU's virtual clock advances one
nanosecond an instruction, so the counts are instructions executed by the
emulated core (deterministic: the same image gives the same counts), not
cycles. Exit 1 when a count exceeds its budget by more than the tolerance or
the image fails; the table goes to stdout, --json writes the results.
"""
import argparse
import json
import subprocess
import sys


def run(machine, cpu, image, timeout_s):
    cmd = ["qemu-system-arm", "-M", machine, "-cpu", cpu, "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", image]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if done.returncode != 0 or "bench done" not in done.stdout:
        sys.stdout.write(done.stdout)
        sys.stderr.write(done.stderr)
        raise SystemExit(f"target_bench: {image} failed (exit {done.returncode})")
    results = {}
    digests = {}
    for line in done.stdout.splitlines():
        parts = line.split()
        if len(parts) == 5 and parts[0] == "digest":
            _, scalar, name, size, value = parts
            digests.setdefault(scalar, {}).setdefault(name, {})[size] = value
            continue
        if len(parts) != 5 or parts[0] != "bench" or parts[1] == "-":
            continue
        _, scalar, name, size, value = parts
        results.setdefault(scalar, {}).setdefault(name, {})[size] = float(value)
    return results, digests


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--core", required=True, help="results key: m4f or m7")
    parser.add_argument("--machine", required=True)
    parser.add_argument("--cpu", required=True)
    parser.add_argument("--image", required=True)
    parser.add_argument("--budgets", help="JSON of budgets; omitted: report only")
    parser.add_argument("--tolerance", type=float, default=0.10)
    parser.add_argument("--json", help="write {core: results} here")
    parser.add_argument("--timeout", type=int, default=900)
    args = parser.parse_args()

    results, digests = run(args.machine, args.cpu, args.image, args.timeout)
    budgets = {}
    expected_digests = {}
    if args.budgets:
        with open(args.budgets) as f:
            stored = json.load(f)
        budgets = stored.get(args.core, {})
        expected_digests = stored.get("digests", {}).get(args.core, {})
    over = []
    print(f"| {args.core} | scalar | measurement | size | instructions | budget |")
    print("|---|---|---|---|---|---|")
    for scalar in sorted(results):
        for name in sorted(results[scalar]):
            for size, value in sorted(results[scalar][name].items(), key=lambda kv: int(kv[0])):
                budget = budgets.get(scalar, {}).get(name, {}).get(size)
                shown = f"{budget:,.0f}" if budget is not None and budget >= 100 else (
                    f"{budget}" if budget is not None else "-")
                print(f"| {args.core} | {scalar} | {name} | {size} | {value:,.2f} | {shown} |")
                if budget is not None and value > budget * (1.0 + args.tolerance):
                    over.append(f"{args.core} {scalar} {name} {size}: {value:,.2f} > {budget:,.2f} + "
                                f"{100 * args.tolerance:.0f} %")
    for scalar in sorted(digests):
        for name in sorted(digests[scalar]):
            shown = ", ".join(f"{size} points {value}" for size, value in
                              sorted(digests[scalar][name].items(), key=lambda kv: int(kv[0])))
            print(f"{args.core} {scalar} {name} digest (the results' bits): {shown}")
    for scalar, names in sorted(expected_digests.items()):
        for name, sizes in sorted(names.items()):
            for size, expected in sorted(sizes.items()):
                got = digests.get(scalar, {}).get(name, {}).get(size)
                if got != expected:
                    over.append(f"{args.core} {scalar} {name} {size} digest: {got} != {expected} (the results "
                                f"changed; if that is meant, store the new digest in {args.budgets})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({args.core: results, "digests": {args.core: digests}}, f, indent=2, sort_keys=True)
    if over:
        print("over budget or changed:\n  " + "\n  ".join(over))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
