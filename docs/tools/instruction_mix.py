#!/usr/bin/env python3
"""Instruction mix of the code a callgrind run collected (docs/performance.md).

The machine has no hardware counters, so this is how we see what the force kernel executes:
run callgrind with per-instruction counts, collecting only inside the kernel, then weigh
each executed instruction by its count and group the mnemonics.

    valgrind --tool=callgrind --dump-instr=yes --compress-pos=no --compress-strings=no \
        --toggle-collect='*run_kernel*' --callgrind-out-file=/tmp/cg.kern \
        target/release/csbdem bench --scene peer --threads 1 --steps 60 --warmup 10
    python3 docs/tools/instruction_mix.py target/release/csbdem /tmp/cg.kern

Needs `objdump` (binutils). Prints the share of each instruction class and of the most
executed mnemonics.
"""

import collections
import re
import subprocess
import sys


def executed_counts(path):
    """Self instruction counts per address (the lines after `calls=` are call costs)."""
    cost = collections.Counter()
    after_call = False
    with open(path) as f:
        for line in f:
            if line.startswith("calls="):
                after_call = True
                continue
            if line.startswith("0x"):
                fields = line.split()
                if not after_call and len(fields) > 2:
                    cost[int(fields[0], 16)] += int(fields[2])
            after_call = False
    return cost


def mnemonics(binary, lo, hi):
    out = subprocess.run(
        ["objdump", "-d", "--no-show-raw-insn", f"--start-address={lo}",
         f"--stop-address={hi + 16}", binary],
        capture_output=True, text=True, check=True).stdout
    table = {}
    for line in out.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(\S+)\s*(.*)", line)
        if m:
            table[int(m.group(1), 16)] = (m.group(2), m.group(3))
    return table


def kind(mnemonic, operands):
    floating = mnemonic.endswith(("sd", "pd")) or mnemonic.startswith("vfm")
    if floating and "mov" in mnemonic:
        if "(" not in operands:
            return "fp register copy"
        return "fp load" if operands.split(",")[0].find("(") >= 0 else "fp store"
    if mnemonic in ("unpcklpd", "unpckhpd", "shufpd", "pshufd", "vpermpd", "vshufpd"):
        return "fp shuffle"
    if floating and "comi" in mnemonic:
        return "fp compare"
    if floating:
        return "fp arithmetic"
    if mnemonic.startswith("j"):
        return "branch"
    if mnemonic.startswith(("mov", "lea")):
        return "integer move / load / store"
    return "other integer"


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    binary, profile = sys.argv[1], sys.argv[2]
    cost = executed_counts(profile)
    if not cost:
        sys.exit(f"{profile}: no per-instruction counts (run callgrind with --dump-instr=yes)")
    table = mnemonics(binary, min(cost), max(cost))
    total = sum(cost.values())
    kinds = collections.Counter()
    names = collections.Counter()
    for address, n in cost.items():
        mnemonic, operands = table.get(address, ("?", ""))
        names[mnemonic] += n
        kinds[kind(mnemonic, operands)] += n
    print(f"instructions executed: {total:,}")
    for k, n in kinds.most_common():
        print(f"  {k:28s} {100 * n / total:5.1f}%")
    print("most executed:", ", ".join(f"{m} {100 * n / total:.1f}%" for m, n in names.most_common(12)))


if __name__ == "__main__":
    main()
