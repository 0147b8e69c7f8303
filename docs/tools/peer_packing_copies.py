#!/usr/bin/env python3
"""LAMMPS data file of the peer packing repeated K times along each axis (docs/performance.md).

`csbdem bench --scene peer --copies K` times the peer scene on the shipped 33,000-ball
packing (assets/lammps_packing_33k.xyzr) repeated K times along x, y and z, in a box of edge
K x 10 mm. This writes the same balls, to the bit, as a LAMMPS data file, so that LAMMPS runs
the same scene with the shared benchmark's input:

    python3 docs/tools/peer_packing_copies.py 2 /tmp/peer_x8.data
    lmp -in ../shared/bench/lammps/in.bench -var data /tmp/peer_x8.data -var L 0.02 \
        -var nwarm 200 -var nsteps 1000 -log /tmp/peer_x8.log -screen none
    python3 ../shared/bench/lammps/parse_log.py /tmp/peer_x8.log lammps_x8

Each copy is the original moved by whole box edges (x + i * 0.01 in double precision, as
csbdem computes it); `%.17g` writes every double so that it reads back to the same bits.
Ball density 2500 kg/m3, as in the peer scene.
"""

import pathlib
import sys

EDGE = 0.01
DENSITY = 2500


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: peer_packing_copies.py K OUT.data   (K: copies along each axis, 1 to 3)")
    try:
        copies = int(sys.argv[1])
    except ValueError:
        sys.exit(f"K: {sys.argv[1]!r} is not a whole number; allowed: 1 to 3")
    if not 1 <= copies <= 3:
        sys.exit(f"K: {copies} is outside the allowed range 1 to 3")
    packing = pathlib.Path(__file__).resolve().parents[2] / "assets" / "lammps_packing_33k.xyzr"
    balls = []
    with open(packing) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            balls.append(tuple(float(v) for v in line.split()))
    edge = copies * EDGE
    with open(sys.argv[2], "w") as out:
        n = len(balls) * copies**3
        out.write(f"LAMMPS data file: {packing.name} repeated {copies} x {copies} x {copies}\n\n")
        out.write(f"{n} atoms\n1 atom types\n\n")
        for axis in "xyz":
            out.write(f"0 {edge!r} {axis}lo {axis}hi\n")
        out.write("\nAtoms # sphere\n\n")
        atom = 0
        for k in range(copies):
            for j in range(copies):
                for i in range(copies):
                    shift = (i * EDGE, j * EDGE, k * EDGE)
                    for x, y, z, r in balls:
                        atom += 1
                        out.write(
                            "%d 1 %.17g %d %.17g %.17g %.17g\n"
                            % (atom, 2 * r, DENSITY, x + shift[0], y + shift[1], z + shift[2])
                        )
    print(f"{n} balls in the box [0, {edge!r}]^3: {sys.argv[2]}")


if __name__ == "__main__":
    main()
