#!/usr/bin/env python3
"""Independent checker of grevit placements files.

Rebuilds every episode from a sequence file (header sequence,x,y,z, or sequence,x,y,z,density) and a
placements file (header sequence,step,x,y,z,dx,dy,dz) without any code shared with the C++
environment, and checks for every placement that
  * steps of a sequence are 0, 1, 2, ... (blocks are placed in arrival order; step = index in the
    sequence) and the sequence exists,
  * the placed extents (dx, dy, dz) are a permutation of the sequence block at that step (with
    --orientations 2, the height must stay the block's z and the footprint is (x,y) or (y,x); with
    --orientations 1, the extents are the block's own (x,y,z)),
  * the block is inside the bin: x, y >= 0, x+dx <= X, y+dy <= Y, z+dz <= Z,
  * z equals the maximum height under the footprint (the block rests where it claims),
  * the stability rule (--stability):
    zhao (default): Zhao et al.'s rule: with s = share of footprint cells at height z and k = number
      of the four corner cells at height z: s > 0.95, or (k >= 3 and s > 0.85), or (k == 4 and s > 0.5)
      (strict, evaluated exactly with fractions);
    pct: PCT's stacking tree (ICLR 2022, space.py), read here from its description: on the floor a
      block stands; otherwise its supports are the placed boxes whose top is z and whose footprint
      overlaps its own; its centre of mass must lie strictly inside the convex hull of the overlap
      rectangles' corners shrunk by 10% toward the hull's vertex mean; its mass goes down to the
      supports (one: all; centre strictly inside one overlap: all to it; two: lever rule between the
      overlap centres; more: minimum-norm least squares over PCT's pairwise equations and "shares sum
      to one"), and every support, with the loads of the blocks on the path down to it replaced by
      their new ones, must pass the same test, down to the floor. Mass = volume x density;
    none: no stability test (PCT's setting 2).
Prints a summary (sequences, placements, the mean packing ratio over the sequences placed) and
exits 1 on the first violations (all are listed, up to 20), 2 on bad usage or unreadable files, 0
when everything holds.
"""
import argparse
import csv
import math
import re
import sys
from fractions import Fraction

# The largest bin grevit accepts (bpp::kMaxBinSide for X and Y, bpp::kMaxBinHeight for Z): larger
# bins are refused up front rather than building a huge heightmap.
MAX_BIN_SIDE = 100
MAX_BIN_HEIGHT = 255
# Fields are ASCII decimal integers of at most 9 digits (str.isdigit() also accepts other scripts'
# digits and superscripts, which int() then rejects or reads as something else).
INTEGER = re.compile(r"[0-9]{1,9}")


def parse_bin(text):
    parts = text.split(",")
    limits = (MAX_BIN_SIDE, MAX_BIN_SIDE, MAX_BIN_HEIGHT)
    if len(parts) != 3 or not all(INTEGER.fullmatch(p) and 1 <= int(p) <= m for p, m in zip(parts, limits)):
        raise SystemExit2("--bin '%s': expected X,Y,Z, integers with X and Y in 1..%d and Z in 1..%d"
                          % (text, MAX_BIN_SIDE, MAX_BIN_HEIGHT))
    return tuple(int(p) for p in parts)


class SystemExit2(Exception):
    pass


def read_csv(path, header, optional_last=None):
    """Rows of integers under `header`; with optional_last, a header that adds that column is
    accepted too, its field a positive finite number (the rows then end in a float)."""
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
    extended = header + [optional_last] if optional_last else None
    if not rows or (rows[0][1] != header and rows[0][1] != extended):
        raise SystemExit2("%s:1: expected header %s%s" % (path, ",".join(header),
                          " or " + ",".join(extended) if extended else ""))
    with_last = rows[0][1] == extended
    out = []
    for i, r in rows[1:]:
        if not r:
            continue
        ints = r[:len(header)]
        if len(r) != len(header) + with_last or not all(INTEGER.fullmatch(v.strip()) for v in ints):
            shown = repr(r) if len(repr(r)) <= 200 else repr(r)[:200] + "..."
            raise SystemExit2("%s:%d: expected %d non-negative integers of at most 9 digits%s, got %s"
                              % (path, i, len(header), " and a " + optional_last if with_last else "", shown))
        row = [int(v) for v in ints]
        if with_last:
            try:
                value = float(r[-1])
            except ValueError:
                value = float("nan")
            if not (math.isfinite(value) and value > 0):
                raise SystemExit2("%s:%d: %s '%s': expected a positive number" % (path, i, optional_last, r[-1][:40]))
            row.append(value)
        out.append((i, row))
    return out


def stable(cells_at_z, cells, corners):
    s = Fraction(cells_at_z, cells)
    return s > Fraction(95, 100) or (corners >= 3 and s > Fraction(85, 100)) or (corners == 4 and s > Fraction(1, 2))


# ---- PCT's stacking tree, as its paper and code describe it (own reading, own arithmetic).

def convex_hull(points):
    """Counter-clockwise vertices of the convex hull of integer points (gift wrapping; points on an
    edge are not vertices)."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts
    start = pts[0]
    hull = [start]
    current = start
    while True:
        candidate = None
        for p in pts:
            if p == current:
                continue
            if candidate is None:
                candidate = p
                continue
            turn = (candidate[0] - current[0]) * (p[1] - current[1]) - (candidate[1] - current[1]) * (p[0] - current[0])
            # p is to the right of current->candidate (clockwise), or on that line and farther away
            farther = ((p[0] - current[0]) ** 2 + (p[1] - current[1]) ** 2 >
                       (candidate[0] - current[0]) ** 2 + (candidate[1] - current[1]) ** 2)
            if turn < 0 or (turn == 0 and farther):
                candidate = p
        current = candidate
        if current == start:
            return hull
        hull.append(current)


def shrunk_support_polygon(rects):
    corners = []
    for (x1, y1, x2, y2) in rects:
        corners += [(x1, y1), (x1, y2), (x2, y1), (x2, y2)]
    hull = convex_hull(corners)
    mx = sum(p[0] for p in hull) / len(hull)
    my = sum(p[1] for p in hull) / len(hull)
    return [(x - 0.1 * (x - mx), y - 0.1 * (y - my)) for (x, y) in hull]


# A centre of mass is a sum of products: one exactly on an edge or on a contact's border comes out a
# rounding error to either side. Within MARGIN of it counts as on it (outside), as in grevit's rule,
# so that no decision turns on the order of a sum.
MARGIN = 1e-9


def strictly_inside(poly, px, py):
    if not (math.isfinite(px) and math.isfinite(py)) or len(poly) < 3:
        return False
    n = len(poly)
    for i in range(n):
        (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) <= MARGIN:
            return False
    return True


def min_norm_least_squares(rows, rhs):
    """x minimising |A x - b| with the smallest norm, singular values below eps * max(m, n) * the
    largest treated as zero (numpy.linalg.lstsq's default): one-sided Jacobi SVD."""
    m, n = len(rows), len(rows[0])
    U = [list(r) for r in rows]  # columns of U are rotated in place
    V = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for _ in range(60):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = sum(U[i][p] * U[i][p] for i in range(m))
                beta = sum(U[i][q] * U[i][q] for i in range(m))
                gamma = sum(U[i][p] * U[i][q] for i in range(m))
                norms = math.sqrt(alpha) * math.sqrt(beta)  # not sqrt(alpha * beta): tiny columns underflow
                if gamma == 0 or norms == 0 or abs(gamma) <= 1e-15 * norms:
                    continue
                off = max(off, abs(gamma) / norms)
                zeta = (beta - alpha) / (2 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1 + zeta * zeta))
                c = 1 / math.sqrt(1 + t * t)
                s_ = c * t
                for i in range(m):
                    up, uq = U[i][p], U[i][q]
                    U[i][p], U[i][q] = c * up - s_ * uq, s_ * up + c * uq
                for i in range(n):
                    vp, vq = V[i][p], V[i][q]
                    V[i][p], V[i][q] = c * vp - s_ * vq, s_ * vp + c * vq
        if off <= 1e-15:
            break
    sigma = [math.sqrt(sum(U[i][j] ** 2 for i in range(m))) for j in range(n)]
    cutoff = 2.220446049250313e-16 * max(m, n) * max(sigma)
    x = [0.0] * n
    for j in range(n):
        if sigma[j] <= cutoff:
            continue
        coef = sum(U[i][j] * rhs[i] for i in range(m)) / (sigma[j] * sigma[j])
        for i in range(n):
            x[i] += V[i][j] * coef
    return x


def shares_of_load(rects, cx, cy):
    """(share, load x, load y) per support of a load centred at (cx, cy), PCT's arithmetic."""
    if len(rects) == 1:
        return [(1.0, cx, cy)]
    for k, (x1, y1, x2, y2) in enumerate(rects):
        if x1 + MARGIN < cx < x2 - MARGIN and y1 + MARGIN < cy < y2 - MARGIN:
            return [(1.0 if i == k else 0.0, cx, cy) for i in range(len(rects))]
    centres = [((x1 + x2) / 2, (y1 + y2) / 2) for (x1, y1, x2, y2) in rects]
    if len(rects) == 2:
        (ax, ay), (bx, by) = centres
        ux, uy = ax - bx, ay - by
        l2 = ux * ux + uy * uy
        return [(abs((cx - bx) * ux + (cy - by) * uy) / l2, ax, ay),
                (abs((cx - ax) * ux + (cy - ay) * uy) / l2, bx, by)]
    n = len(rects)
    rows = []
    for i in range(n - 1):
        for j in range(i + 1, n):
            ux, uy = centres[i][0] - centres[j][0], centres[i][1] - centres[j][1]
            denominator = (cx - centres[i][0]) * ux + (cy - centres[i][1]) * uy
            row = [0.0] * n
            if abs(denominator) > MARGIN:
                row[i] = 1.0
                row[j] = -abs((cx - centres[j][0]) * ux + (cy - centres[j][1]) * uy) / denominator
            rows.append(row)
    rows.append([1.0] * n)
    x = min_norm_least_squares(rows, [0.0] * (len(rows) - 1) + [1.0])
    return [(x[i], centres[i][0], centres[i][1]) for i in range(n)]


class Tower:
    """The placed boxes of one bin, their supports and the loads resting on each."""

    def __init__(self):
        self.boxes = []      # (x, y, z, dx, dy, dz, mass)
        self.supports = []   # per box: [(index below, overlap rectangle)]
        self.loads = []      # per box: {index above: (mass, x, y)} handed to it

    def supports_of(self, x, y, z, dx, dy):
        out = []
        for k, (bx, by, bz, bdx, bdy, bdz, _) in enumerate(self.boxes):
            if bz + bdz != z:
                continue
            x1, y1, x2, y2 = max(x, bx), max(y, by), min(x + dx, bx + bdx), min(y + dy, by + bdy)
            if x1 < x2 and y1 < y2:
                out.append((k, (x1, y1, x2, y2)))
        return out

    def weight(self, k, replaced):
        """Box k's total mass and centre, with the loads in `replaced` ({above: (m, x, y)}) in place
        of the ones it carries now."""
        x, y, z, dx, dy, dz, mass = self.boxes[k]
        m, mx, my = mass, mass * (x + dx / 2), mass * (y + dy / 2)
        for above, load in self.loads[k].items():
            if above not in replaced:
                m, mx, my = m + load[0], mx + load[0] * load[1], my + load[0] * load[2]
        for (lm, lx, ly) in replaced.values():
            m, mx, my = m + lm, mx + lm * lx, my + lm * ly
        return m, mx, my

    def holds(self, below, path):
        """Whether the boxes `below` hold up under the new loads handed down along `path` (the boxes
        of the chain down to them, with their new loads: {(above, below): (m, x, y)})."""
        for k in below:
            if self.boxes[k][2] == 0:
                continue  # on the floor
            replaced = {a: load for (a, b), load in path.items() if b == k}
            m, mx, my = self.weight(k, replaced)
            if not m > 0:
                return False
            cx, cy = mx / m, my / m
            rects = [r for (_, r) in self.supports[k]]
            if not strictly_inside(shrunk_support_polygon(rects), cx, cy):
                return False
            handed = shares_of_load(rects, cx, cy)
            deeper = dict(path)
            for (j, _), (share, lx, ly) in zip(self.supports[k], handed):
                deeper[(k, j)] = (m * share, lx, ly)
            if not self.holds([j for (j, _) in self.supports[k]], deeper):
                return False
        return True

    def stable(self, x, y, z, dx, dy, dz, mass):
        if z == 0:
            return True
        sup = self.supports_of(x, y, z, dx, dy)
        rects = [r for (_, r) in sup]
        cx, cy = x + dx / 2, y + dy / 2
        if not sup or not strictly_inside(shrunk_support_polygon(rects), cx, cy):
            return False
        path = {}
        for (k, r), (share, lx, ly) in zip(sup, shares_of_load(rects, cx, cy)):
            path[("new", k)] = (mass * share, lx, ly)
        return self.holds([k for (k, _) in sup], path)

    def place(self, x, y, z, dx, dy, dz, mass):
        self.boxes.append((x, y, z, dx, dy, dz, mass))
        self.supports.append(self.supports_of(x, y, z, dx, dy) if z > 0 else [])
        self.loads.append({})
        # Every load again, top boxes first: a box hands down its own mass and all it carries.
        for k in self.loads:
            k.clear()
        for k in sorted(range(len(self.boxes)), key=lambda i: -self.boxes[i][2]):
            if not self.supports[k]:
                continue
            m, mx, my = self.weight(k, {})
            rects = [r for (_, r) in self.supports[k]]
            for (j, _), (share, lx, ly) in zip(self.supports[k], shares_of_load(rects, mx / m, my / m)):
                self.loads[j][k] = (m * share, lx, ly)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", required=True, help="X,Y,Z")
    ap.add_argument("--sequences", required=True)
    ap.add_argument("--placements", required=True)
    ap.add_argument("--orientations", type=int, default=6, choices=[1, 2, 6])
    ap.add_argument("--stability", default="zhao", choices=["zhao", "pct", "none"])
    args = ap.parse_args(argv)
    try:
        X, Y, Z = parse_bin(args.bin)
        seqs = {}
        density = {}
        for line, row in read_csv(args.sequences, ["sequence", "x", "y", "z"], "density"):
            seqs.setdefault(row[0], []).append(tuple(row[1:4]))
            density.setdefault(row[0], []).append(row[4] if len(row) > 4 else 1.0)
        places = read_csv(args.placements, ["sequence", "step", "x", "y", "z", "dx", "dy", "dz"])
    except SystemExit2 as e:
        print("check_placements: error: %s" % e, file=sys.stderr)
        return 2

    errors = []
    towers = {}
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
            towers[s] = Tower()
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
        mass = dx * dy * dz * density[s][step]
        if args.stability == "zhao":
            at_z = sum(1 for v in foot if v == z)
            corners = sum(1 for (i, j) in ((x, y), (x + dx - 1, y), (x, y + dy - 1), (x + dx - 1, y + dy - 1)) if h[i][j] == z)
            if not stable(at_z, dx * dy, corners):
                bad(line, "unstable: %d of %d cells supported, %d corners" % (at_z, dx * dy, corners))
                continue
        elif args.stability == "pct":
            if not towers[s].stable(x, y, z, dx, dy, dz, mass):
                bad(line, "unstable under PCT's rule: its centre of mass, or that of a box under it, leaves the "
                          "shrunk support polygon")
                continue
            towers[s].place(x, y, z, dx, dy, dz, mass)
        for i in range(x, x + dx):
            for j in range(y, y + dy):
                h[i][j] = z + dz
        volume[s] += dx * dy * dz

    # The mean is over the sequences the file places blocks of: a run with --count N places only
    # the first N of a longer sequence file, and the others are not packings at all.
    n_seq = len(seqs)
    placed = [s for s in seqs if s in volume]
    ratios = [volume[s] / float(X * Y * Z) for s in placed]
    mean = sum(ratios) / len(ratios) if ratios else 0.0
    counted = "%d sequences" % n_seq if len(placed) == n_seq else "%d of %d sequences placed" % (len(placed), n_seq)
    print("check_placements: %s, %d placements, mean packing ratio %.4f, %d violation(s)"
          % (counted, len(places), mean, len(errors)))
    for e in errors[:20]:
        print(e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
