#!/usr/bin/env python3
"""Independent checker of grevit placements files.

Rebuilds every episode from a sequence file (header sequence,x,y,z) and a placements file (header
sequence,step,x,y,z,dx,dy,dz) without any code shared with the C++ environment, and checks for every
placement that
  * steps of a sequence are 0, 1, 2, ... (blocks are placed in arrival order; step = index in the
    sequence) and the sequence exists,
  * the placed extents (dx, dy, dz) are a permutation of the sequence block at that step (with
    --orientations 2, the height must stay the block's z and the footprint is (x,y) or (y,x); with
    --orientations 1, the extents are the block's own (x,y,z)),
  * the block is inside the bin: x, y >= 0, x+dx <= X, y+dy <= Y, z+dz <= Z,
  * z equals the maximum height under the footprint (the block rests where it claims),
  * the stability rule of Zhao et al.: with s = share of footprint cells at height z and k = number
    of the four corner cells at height z: s > 0.95, or (k >= 3 and s > 0.85), or (k == 4 and s > 0.5)
    (strict, evaluated exactly with fractions).
Prints a summary (sequences, placements, mean packing ratio) and exits 1 on the first violations
(all are listed, up to 20), 2 on bad usage or unreadable files, 0 when everything holds.
"""
import argparse
import csv
import re
import sys
from fractions import Fraction

# The largest bin side grevit accepts (bpp::kMaxBinSide): larger bins are refused up front rather
# than building a huge heightmap.
MAX_BIN_SIDE = 32
# Fields are ASCII decimal integers of at most 9 digits (str.isdigit() also accepts other scripts'
# digits and superscripts, which int() then rejects or reads as something else).
INTEGER = re.compile(r"[0-9]{1,9}")


def parse_bin(text):
    parts = text.split(",")
    if len(parts) != 3 or not all(INTEGER.fullmatch(p) and 1 <= int(p) <= MAX_BIN_SIDE for p in parts):
        raise SystemExit2("--bin '%s': expected X,Y,Z, integers in 1..%d" % (text, MAX_BIN_SIDE))
    return tuple(int(p) for p in parts)


class SystemExit2(Exception):
    pass


def read_csv(path, header):
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            for r in reader:
                rows.append((reader.line_num, r))
    except OSError as e:
        raise SystemExit2("%s: cannot read: %s" % (path, e))
    except UnicodeDecodeError as e:
        raise SystemExit2("%s: not UTF-8 text (byte %d): expected a CSV file" % (path, e.start))
    except csv.Error as e:  # e.g. a field longer than the csv module's limit
        raise SystemExit2("%s:%d: malformed CSV: %s" % (path, len(rows) + 1, e))
    if not rows or rows[0][1] != header:
        raise SystemExit2("%s:1: expected header %s" % (path, ",".join(header)))
    out = []
    for i, r in rows[1:]:
        if not r:
            continue
        if len(r) != len(header) or not all(INTEGER.fullmatch(v.strip()) for v in r):
            shown = repr(r) if len(repr(r)) <= 200 else repr(r)[:200] + "..."
            raise SystemExit2("%s:%d: expected %d non-negative integers of at most 9 digits, got %s"
                              % (path, i, len(header), shown))
        out.append((i, [int(v) for v in r]))
    return out


def stable(cells_at_z, cells, corners):
    s = Fraction(cells_at_z, cells)
    return s > Fraction(95, 100) or (corners >= 3 and s > Fraction(85, 100)) or (corners == 4 and s > Fraction(1, 2))


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", required=True, help="X,Y,Z")
    ap.add_argument("--sequences", required=True)
    ap.add_argument("--placements", required=True)
    ap.add_argument("--orientations", type=int, default=6, choices=[1, 2, 6])
    args = ap.parse_args(argv)
    try:
        X, Y, Z = parse_bin(args.bin)
        seqs = {}
        for line, (s, x, y, z) in read_csv(args.sequences, ["sequence", "x", "y", "z"]):
            seqs.setdefault(s, []).append((x, y, z))
        places = read_csv(args.placements, ["sequence", "step", "x", "y", "z", "dx", "dy", "dz"])
    except SystemExit2 as e:
        print("check_placements: error: %s" % e, file=sys.stderr)
        return 2

    errors = []
    height = {}
    next_step = {}
    volume = {}

    def bad(line, msg):
        errors.append("%s:%d: %s" % (args.placements, line, msg))

    for line, (s, step, x, y, z, dx, dy, dz) in places:
        if s not in seqs:
            bad(line, "sequence %d is not in %s" % (s, args.sequences))
            continue
        if s not in height:
            height[s] = [[0] * Y for _ in range(X)]
            next_step[s] = 0
            volume[s] = 0
        h = height[s]
        if step != next_step[s]:
            bad(line, "sequence %d: step %d, expected %d (blocks are placed in arrival order)" % (s, step, next_step[s]))
            continue
        next_step[s] += 1
        if step >= len(seqs[s]):
            bad(line, "sequence %d has only %d blocks" % (s, len(seqs[s])))
            continue
        bx, by, bz = seqs[s][step]
        if args.orientations == 6:
            ok_ext = sorted((dx, dy, dz)) == sorted((bx, by, bz))
        elif args.orientations == 1:
            ok_ext = (dx, dy, dz) == (bx, by, bz)
        else:
            ok_ext = dz == bz and sorted((dx, dy)) == sorted((bx, by))
        if not ok_ext:
            bad(line, "extents %dx%dx%d are not an allowed orientation of block %dx%dx%d" % (dx, dy, dz, bx, by, bz))
            continue
        if dx < 1 or dy < 1 or dz < 1 or x + dx > X or y + dy > Y or z + dz > Z:
            bad(line, "block at (%d,%d,%d) size %dx%dx%d leaves the bin %dx%dx%d" % (x, y, z, dx, dy, dz, X, Y, Z))
            continue
        foot = [h[i][j] for i in range(x, x + dx) for j in range(y, y + dy)]
        top = max(foot)
        if z != top:
            bad(line, "z = %d but the highest cell under the footprint is at %d" % (z, top))
            continue
        at_z = sum(1 for v in foot if v == z)
        corners = sum(1 for (i, j) in ((x, y), (x + dx - 1, y), (x, y + dy - 1), (x + dx - 1, y + dy - 1)) if h[i][j] == z)
        if not stable(at_z, dx * dy, corners):
            bad(line, "unstable: %d of %d cells supported, %d corners" % (at_z, dx * dy, corners))
            continue
        for i in range(x, x + dx):
            for j in range(y, y + dy):
                h[i][j] = z + dz
        volume[s] += dx * dy * dz

    n_seq = len(seqs)
    ratios = [volume.get(s, 0) / float(X * Y * Z) for s in seqs]
    mean = sum(ratios) / len(ratios) if ratios else 0.0
    print("check_placements: %d sequences, %d placements, mean packing ratio %.4f, %d violation(s)"
          % (n_seq, len(places), mean, len(errors)))
    for e in errors[:20]:
        print(e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
